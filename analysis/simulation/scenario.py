"""Write the SUMO files of the straight freeway: network, routes (driver-type flows), config.

The road runs along SUMO's +X axis at Y <= 0 (lanes spread to the right of the edge line, so the
left edge of the road is the line Y = 0 and SUMO X equals road ``x``)::

    approach (-approach_m .. 0)  |  section (0 .. length_m, recorded)  |  exit (length_m .. +exit_m)

With ``on_ramp=True`` a one-lane ramp joins at X = 0 from the right and feeds an auxiliary lane
(the section's first ``ramp_merge_m`` metres are the edge ``merge`` with ``lanes + 1`` lanes; the
auxiliary lane ends there and its vehicles must merge left), like the Powell St on-ramp of the
NGSIM I-80 section. The network is built by SUMO's own ``netconvert`` from plain XML.

This module writes files only; it needs the ``netconvert`` binary (the ``sim`` extra) but never
imports ``libsumo``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from analysis.errors import InputError, SimulationError
from analysis.road import Road
from analysis.simulation.drivers import DEFAULT_MIX, DRIVER_TYPES, EGO_TYPE, DriverType, parse_mix
from analysis.sumo_geometry import SumoRoad

__all__ = [
    "FreewayLayout",
    "PlacedVehicle",
    "ScenarioFiles",
    "SimulationError",
    "find_sumo_binary",
    "write_scenario",
]


@dataclass(frozen=True)
class FreewayLayout(Road):
    """Geometry of the straight freeway: an :class:`analysis.road.Road` with its extent.

    Attributes
    ----------
    lanes : int
        Through lanes (I-80: 5 plus an auxiliary lane).
    lane_width : float
        Lane width [m] (:data:`analysis.road.DEFAULT_LANE_WIDTH`; 12 ft = 3.66 m on I-80).
    length_m : float
        Recorded section length [m] (I-80 study area: about 500 m).
    approach_m : float
        Unrecorded road before the section where vehicles enter and settle [m].
    exit_m : float
        Unrecorded road after the section, so the end of the network does not disturb it [m].
    speed_limit : float
        [m/s]; 29.06 m/s = 65 mph.
    on_ramp : bool
        Add a one-lane on-ramp at the section start with an auxiliary lane.
    ramp_merge_m : float
        Length of the auxiliary lane [m].
    """

    lanes: int = 5
    length_m: float = 500.0
    approach_m: float = 300.0
    exit_m: float = 150.0
    speed_limit: float = 29.06
    on_ramp: bool = False
    ramp_merge_m: float = 200.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("length_m", "approach_m", "exit_m", "speed_limit"):
            if not getattr(self, name) > 0:
                raise InputError(f"`{name}` must be > 0; got {getattr(self, name)}")
        if self.on_ramp and not 0 < self.ramp_merge_m < self.length_m:
            raise InputError(
                f"`ramp_merge_m` must be in (0, length_m={self.length_m}); got {self.ramp_merge_m}"
            )

    @property
    def section_edges(self) -> tuple[str, ...]:
        """SUMO edges that make up the recorded section, in order of travel."""
        return ("merge", "section") if self.on_ramp else ("section",)

    @property
    def total_lanes(self) -> int:
        """Lanes across the section, counting the auxiliary lane."""
        return self.lanes + (1 if self.on_ramp else 0)


@dataclass(frozen=True)
class PlacedVehicle:
    """One explicit vehicle (a tailgater, a weaver, the ego...) added to the flows.

    Attributes
    ----------
    id : str
        SUMO vehicle id (must not start with ``f_``, the flows' prefix).
    vtype : str
        A key of :data:`DRIVER_TYPES`, or ``"ego"`` (:data:`EGO_TYPE`).
    depart_s : float
        Departure time [s].
    lane : int
        Road-frame lane, 1 = leftmost.
    x_m : float
        Road-frame position of the front bumper at departure [m]; negative = on the approach.
    speed : float or None
        Departure speed [m/s]; None = the largest safe speed (``departSpeed="max"``).
    """

    id: str
    vtype: str
    depart_s: float
    lane: int
    x_m: float = 0.0
    speed: float | None = None


@dataclass(frozen=True)
class ScenarioFiles:
    """Paths of a written scenario, plus what is needed to run and convert it."""

    directory: Path
    net: Path
    routes: Path
    extra_routes: Path | None
    config: Path
    geometry: SumoRoad
    layout: FreewayLayout
    step_s: float
    lateral_resolution_m: float
    end_s: float
    seed: int
    types: Mapping[str, DriverType] = field(default_factory=dict)


def find_sumo_binary(name: str) -> str:
    """Path of a SUMO executable (``sumo``, ``netconvert``...).

    Looks beside the running Python first (the venv's ``bin`` of the ``eclipse-sumo`` wheel),
    then on ``PATH``.

    Raises
    ------
    SimulationError
        If the executable is nowhere to be found, saying how to install it.
    """
    here = Path(sys.executable).parent / name
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    found = shutil.which(name)
    if found is None:
        raise SimulationError(
            f"SUMO tool {name!r} not found beside {sys.executable} or on PATH; "
            "install the `sim` extra (pip install -e '.[sim]')"
        )
    return found


def _xml_element(tag: str, attrs: Mapping[str, object], indent: str = "    ") -> str:
    body = " ".join(f"{k}={quoteattr(str(v))}" for k, v in attrs.items())
    return f"{indent}<{tag} {body}/>\n"


_Node = tuple[str, float, float]  # id, x, y [m]
_Edge = tuple[str, str, str, int]  # id, from node, to node, lanes
_Connection = tuple[str, str, int, int]  # from edge, to edge, from lane, to lane


def _write_network(directory: Path, layout: FreewayLayout) -> Path:
    """Write the plain node/edge/connection files of ``layout`` and netconvert them."""
    nodes, edges, connections, ramp_shape = _network_parts(layout)
    nod = directory / "freeway.nod.xml"
    edg = directory / "freeway.edg.xml"
    con = directory / "freeway.con.xml"
    nod.write_text(
        "<nodes>\n"
        + "".join(
            _xml_element("node", {"id": i, "x": f"{x:g}", "y": f"{y:g}", "type": "priority"})
            for i, x, y in nodes
        )
        + "</nodes>\n"
    )
    edg.write_text(
        "<edges>\n"
        + "".join(
            _xml_element(
                "edge",
                {
                    "id": e,
                    "from": a,
                    "to": b,
                    "numLanes": k,
                    "speed": f"{layout.speed_limit:g}",
                    "width": f"{layout.lane_width:g}",
                    "spreadType": "right",
                }
                | ({"shape": ramp_shape} if e == "ramp" else {}),
            )
            for e, a, b, k in edges
        )
        + "</edges>\n"
    )
    con.write_text(
        "<connections>\n"
        + "".join(
            _xml_element("connection", {"from": a, "to": b, "fromLane": i, "toLane": j})
            for a, b, i, j in connections
        )
        + "</connections>\n"
    )
    return _netconvert(nod, edg, con, directory / "freeway.net.xml")


def _network_parts(
    layout: FreewayLayout,
) -> tuple[list[_Node], list[_Edge], list[_Connection], str]:
    """Nodes, edges, lane connections and the ramp's shape of the freeway (with its ramp)."""
    n, w = layout.lanes, layout.lane_width
    start_x = layout.ramp_merge_m if layout.on_ramp else 0.0
    nodes: list[_Node] = [
        ("in", -layout.approach_m, 0.0),
        ("start", 0.0, 0.0),
        ("end", layout.length_m, 0.0),
        ("out", layout.length_m + layout.exit_m, 0.0),
    ]
    edges: list[_Edge] = [
        ("approach", "in", "start", n),
        ("section", "merge_end" if layout.on_ramp else "start", "end", n),
        ("exit", "end", "out", n),
    ]
    connections: list[_Connection] = []
    ramp_shape = ""
    if layout.on_ramp:
        # the ramp comes in at a slant and runs parallel for its last 100 m, so the junction
        # at the section start stays small (a slanted end would make netconvert build a
        # junction tens of metres long)
        nodes += [("ramp_in", -250.0, -n * w - 40.0), ("merge_end", start_x, 0.0)]
        ramp_shape = f"-250,{-n * w - 40:g} -100,{-n * w:g} 0,{-n * w:g}"
        edges += [("ramp", "ramp_in", "start", 1), ("merge", "start", "merge_end", n + 1)]
        # through lanes keep their place counted from the left; the ramp feeds the new lane 0
        connections += [("approach", "merge", i, i + 1) for i in range(n)]
        connections += [("ramp", "merge", 0, 0)]
        # the auxiliary lane (merge lane 0) has no continuation: its vehicles must merge left
        connections += [("merge", "section", i + 1, i) for i in range(n)]
    return nodes, edges, connections, ramp_shape


def _netconvert(nod: Path, edg: Path, con: Path, net: Path) -> Path:
    """Build ``net`` from the plain files with SUMO's netconvert."""
    cmd = [
        find_sumo_binary("netconvert"),
        "--node-files", str(nod),
        "--edge-files", str(edg),
        "--connection-files", str(con),
        "--output-file", str(net),
        "--offset.disable-normalization", "true",
        "--no-turnarounds", "true",
        "--junctions.corner-detail", "0",
        "--no-warnings", "true",
        "--output.street-names", "false",
        "--write-license", "false",
    ]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SimulationError(f"netconvert failed ({done.returncode}): {done.stderr.strip()}")
    return net


def _vtype_xml(t: DriverType) -> str:
    return _xml_element("vType", t.vtype_attributes())


def _placed_route(layout: FreewayLayout, v: PlacedVehicle) -> tuple[list[str], str, float, int]:
    """Edges, departure edge, position on it [m] and SUMO lane index for a placed vehicle."""
    if v.x_m < 0:
        if v.x_m < -layout.approach_m:
            raise InputError(f"vehicle {v.id!r}: x_m={v.x_m} is before the road start")
        edge, pos = "approach", layout.approach_m + v.x_m
    elif layout.on_ramp and v.x_m < layout.ramp_merge_m:
        edge, pos = "merge", v.x_m
    elif v.x_m <= layout.length_m:
        edge, pos = "section", v.x_m - (layout.ramp_merge_m if layout.on_ramp else 0.0)
    else:
        raise InputError(f"vehicle {v.id!r}: x_m={v.x_m} is past the section end")
    lanes_here = layout.lanes + (1 if edge == "merge" else 0)
    if not 1 <= v.lane <= lanes_here:
        raise InputError(f"vehicle {v.id!r}: lane {v.lane} not in 1..{lanes_here} on edge {edge}")
    order = ["approach", *layout.section_edges, "exit"]
    return order[order.index(edge) :], edge, pos, lanes_here - v.lane


def write_scenario(
    directory: str | Path,
    *,
    layout: FreewayLayout = FreewayLayout(),
    demand_vphpl: float = 800.0,
    mix: Mapping[str, float] | str = DEFAULT_MIX,
    end_s: float = 360.0,
    seed: int = 0,
    extra_vehicles: Sequence[PlacedVehicle] = (),
    ramp_demand_vph: float = 300.0,
    step_s: float = 0.1,
    lateral_resolution_m: float = 0.8,
) -> ScenarioFiles:
    """Write net, routes and a ``.sumocfg`` for the freeway into ``directory`` and return paths.

    Parameters
    ----------
    directory : path
        Created if missing; files are named ``freeway.*``.
    layout : FreewayLayout
    demand_vphpl : float
        Mean demand per through lane [veh/h/lane]; arrivals are Poisson per driver type.
    mix : mapping or str
        Share of each driver type (see :func:`parse_mix`).
    end_s : float
        Time at which the flows stop and the simulation ends [s].
    seed : int
        SUMO's random seed (written into the config).
    extra_vehicles : sequence of PlacedVehicle
        Explicit vehicles on top of the flows (written to a second route file).
    ramp_demand_vph : float
        On-ramp demand [veh/h] when ``layout.on_ramp``.
    step_s : float
        Simulation step [s] (0.1 s = NGSIM's 10 Hz).
    lateral_resolution_m : float
        Sublane width of SUMO's sublane model [m].

    Raises
    ------
    InputError
        On a bad argument, naming it. :class:`SimulationError` if netconvert fails.
    """
    _check_run_settings(layout, demand_vphpl, end_s, step_s, lateral_resolution_m)
    shares = parse_mix(mix)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    net = _write_network(directory, layout)
    routes = directory / "freeway.rou.xml"
    flows = _flows(layout, shares, demand_vphpl, ramp_demand_vph)
    routes.write_text(_routes_xml(layout, flows, end_s))
    extra_routes: Path | None = None
    if extra_vehicles:
        extra_routes = directory / "freeway.extra.rou.xml"
        extra_routes.write_text(_extra_routes_xml(layout, extra_vehicles))
    route_files = routes.name + (f",{extra_routes.name}" if extra_routes else "")
    config = directory / "freeway.sumocfg"
    config.write_text(_config_xml(net, route_files, end_s, step_s, lateral_resolution_m, seed))
    return ScenarioFiles(
        directory=directory,
        net=net,
        routes=routes,
        extra_routes=extra_routes,
        config=config,
        geometry=_section_geometry(layout),
        layout=layout,
        step_s=step_s,
        lateral_resolution_m=lateral_resolution_m,
        end_s=end_s,
        seed=int(seed),
        types=dict(DRIVER_TYPES),
    )


def _section_geometry(layout: FreewayLayout) -> SumoRoad:
    """The recorded section in SUMO's coordinates, from the layout.

    netconvert trims edges back by the junction sizes, so the section's edges do not start
    exactly at X = 0; the layout itself is exact: left edge on Y = 0, travel along +X.
    """
    return SumoRoad(
        origin_x=0.0,
        origin_y=0.0,
        angle_deg=90.0,
        lane_width=layout.lane_width,
        lanes=layout.total_lanes,
        length_m=layout.length_m,
    )


def _check_run_settings(
    layout: FreewayLayout,
    demand_vphpl: float,
    end_s: float,
    step_s: float,
    lateral_resolution_m: float,
) -> None:
    """Refuse a bad argument of :func:`write_scenario`, naming it."""
    if not demand_vphpl >= 0:
        raise InputError(f"`demand_vphpl` must be >= 0; got {demand_vphpl}")
    if not end_s > 0:
        raise InputError(f"`end_s` must be > 0; got {end_s}")
    if not 0 < step_s <= 1:
        raise InputError(f"`step_s` must be in (0, 1]; got {step_s}")
    if not 0 < lateral_resolution_m <= layout.lane_width:
        raise InputError(
            f"`lateral_resolution_m` must be in (0, lane width]; got {lateral_resolution_m}"
        )


def _flows(
    layout: FreewayLayout,
    shares: Mapping[str, float],
    demand_vphpl: float,
    ramp_demand_vph: float,
) -> list[tuple[str, str, str, float]]:
    """(flow id, driver type, route, rate [veh/s]) of every flow with traffic."""
    flows: list[tuple[str, str, str, float]] = []
    for name, share in shares.items():
        rate = demand_vphpl * layout.lanes * share / 3600.0
        if rate > 0:
            flows.append((f"f_{name}", name, "main", rate))
        if layout.on_ramp and ramp_demand_vph > 0 and share > 0:
            flows.append((f"f_ramp_{name}", name, "ramp", ramp_demand_vph * share / 3600.0))
    return flows


def _routes_xml(
    layout: FreewayLayout, flows: Sequence[tuple[str, str, str, float]], end_s: float
) -> str:
    """The route file: every vehicle type, the main (and ramp) route, the flows."""
    main_route = ["approach", *layout.section_edges, "exit"]
    lines = ["<routes>\n"]
    lines += [_vtype_xml(t) for t in (*DRIVER_TYPES.values(), EGO_TYPE)]
    lines.append(_xml_element("route", {"id": "main", "edges": " ".join(main_route)}))
    if layout.on_ramp:
        ramp_route = ["ramp", *layout.section_edges, "exit"]
        lines.append(_xml_element("route", {"id": "ramp", "edges": " ".join(ramp_route)}))
    for fid, vtype, route, rate in flows:
        lines.append(
            _xml_element(
                "flow",
                {
                    "id": fid,
                    "type": vtype,
                    "route": route,
                    "begin": "0",
                    "end": f"{end_s:g}",
                    # Poisson arrivals: exponential headways drawn from SUMO's seeded RNG
                    "period": f"exp({rate:.6g})",
                    "departLane": "random" if route == "main" else "0",
                    "departSpeed": "max",
                    "departPos": "base",
                },
            )
        )
    lines.append("</routes>\n")
    return "".join(lines)


def _extra_routes_xml(layout: FreewayLayout, extra_vehicles: Sequence[PlacedVehicle]) -> str:
    """The second route file: the placed vehicles, in order of departure."""
    known = {*DRIVER_TYPES, EGO_TYPE.name}
    body = ["<routes>\n"]
    for v in sorted(extra_vehicles, key=lambda v: (v.depart_s, v.id)):
        if v.vtype not in known:
            raise InputError(f"vehicle {v.id!r}: unknown vtype {v.vtype!r}; expected {known}")
        if v.id.startswith("f_"):
            raise InputError(f"vehicle {v.id!r}: ids starting with 'f_' are the flows'")
        edges, _, pos, lane_index = _placed_route(layout, v)
        body.append(
            f'    <vehicle id={quoteattr(v.id)} type="{v.vtype}" depart="{v.depart_s:g}" '
            f'departLane="{lane_index}" departPos="{pos:g}" '
            f'departSpeed="{"max" if v.speed is None else f"{v.speed:g}"}">\n'
            f'        <route edges="{" ".join(edges)}"/>\n    </vehicle>\n'
        )
    body.append("</routes>\n")
    return "".join(body)


def _config_xml(
    net: Path,
    route_files: str,
    end_s: float,
    step_s: float,
    lateral_resolution_m: float,
    seed: int,
) -> str:
    """The ``.sumocfg``: inputs, times, sublane width, seed, quiet reports."""
    return (
        "<configuration>\n"
        "    <input>\n"
        f'        <net-file value="{net.name}"/>\n'
        f'        <route-files value="{route_files}"/>\n'
        "    </input>\n"
        "    <time>\n"
        '        <begin value="0"/>\n'
        f'        <end value="{end_s:g}"/>\n'
        f'        <step-length value="{step_s:g}"/>\n'
        "    </time>\n"
        "    <processing>\n"
        f'        <lateral-resolution value="{lateral_resolution_m:g}"/>\n'
        '        <time-to-teleport value="-1"/>\n'
        '        <collision.action value="warn"/>\n'
        "    </processing>\n"
        "    <random_number>\n"
        f'        <seed value="{int(seed)}"/>\n'
        "    </random_number>\n"
        "    <report>\n"
        '        <no-step-log value="true"/>\n'
        '        <no-warnings value="true"/>\n'
        '        <duration-log.disable value="true"/>\n'
        "    </report>\n"
        "</configuration>\n"
    )
