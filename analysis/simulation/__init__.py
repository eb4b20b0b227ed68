"""SUMO freeway traffic with drivers of known style.

=====================  ======================================================================
module                 job
=====================  ======================================================================
``drivers``            the driver types (:data:`DRIVER_TYPES`): SUMO vType parameters + why
``scenario``           writes net / routes / sumocfg for the freeway (:func:`write_scenario`)
``run``                runs it in libsumo and records the section (:func:`simulate_traffic`)
``sample``             writes / reads NGSIM tracks + ``.types.csv`` (:func:`write_traffic`)
``figures``            box plots of the ten features per driver type
=====================  ======================================================================

SUMO coordinates <-> the canonical road frame (:func:`sumo_to_road`, :class:`SumoRoad`) live in
:mod:`analysis.sumo_geometry`, beside this package, because the FCD reader
(:mod:`analysis.readers.sumo_fcd`) needs them too and this package imports the readers; they
are re-exported here.

Importing this package never imports ``libsumo``; only running a simulation does.
"""

from analysis.simulation.drivers import (
    DEFAULT_MIX,
    DRIVER_TYPES,
    EGO_TYPE,
    DriverType,
    Weave,
    parse_mix,
)
from analysis.simulation.run import (
    SimulationResult,
    WeavingController,
    run_scenario,
    simulate_traffic,
)
from analysis.simulation.sample import (
    SAMPLE_TRAFFIC,
    SAMPLE_TRAFFIC_TYPES,
    read_driver_types,
    types_path,
    write_traffic,
)
from analysis.simulation.scenario import (
    FreewayLayout,
    PlacedVehicle,
    ScenarioFiles,
    SimulationError,
    find_sumo_binary,
    write_scenario,
)
from analysis.sumo_geometry import SumoRoad, road_to_sumo, sumo_to_road

__all__ = [
    "DEFAULT_MIX",
    "DRIVER_TYPES",
    "EGO_TYPE",
    "SAMPLE_TRAFFIC",
    "SAMPLE_TRAFFIC_TYPES",
    "DriverType",
    "FreewayLayout",
    "PlacedVehicle",
    "ScenarioFiles",
    "SimulationError",
    "SimulationResult",
    "SumoRoad",
    "Weave",
    "WeavingController",
    "find_sumo_binary",
    "parse_mix",
    "read_driver_types",
    "road_to_sumo",
    "run_scenario",
    "simulate_traffic",
    "sumo_to_road",
    "types_path",
    "write_scenario",
    "write_traffic",
]
