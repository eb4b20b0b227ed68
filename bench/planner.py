"""Planner speed: the proximity cost kernel [ns per candidate×neighbour×step] against a plain
reference, the whole library evaluation, and the HTTP endpoint's latency against a real uvicorn
server on loopback.

    .venv/bin/python bench/planner.py [--requests 400]

Targets (set with the planner): kernel ≤ 10 ns per element; endpoint p50 ≤ 5 ms, p99 ≤ 20 ms for 30
neighbours with scores and the default candidate set. Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from analysis.navigation import (  # noqa: E402
    Ego,
    Neighbor,
    NeighborScores,
    PlannerRoad,
    ProximityParams,
    Scene,
    evaluate,
    sample_candidates,
)
from analysis.navigation.costs import (  # noqa: E402
    effective_distance,
    proximity_integrals,
    tdbm_proximity,
)
from analysis.road import DEFAULT_LANE_WIDTH, Road  # noqa: E402

ROAD = Road(lanes=3)


def traffic(n: int, rng: np.random.Generator, spread: float) -> dict[str, np.ndarray]:
    lane = rng.integers(1, 4, n)
    return {
        "x": rng.uniform(-spread, spread, n),
        "y": ROAD.lane_centre(lane) + rng.normal(0, 0.3, n),
        "speed": rng.uniform(18, 32, n),
        "s": rng.uniform(-6, 6, n),
        "att": rng.uniform(-2, 2, (n, 4)),
    }


def reference_kernel(ex, ey, nx, ny, place_w, far_w, *, dt, road, params):  # type: ignore[no-untyped-def]
    """Plain float64 numpy: the elementwise formula, the place by np.where, no tricks."""
    dx = nx[None] - ex[:, None]
    dy = ny[None] - ey[:, None]
    d = effective_distance(dx, dy, params.lateral_scale)
    place = road.relative_place(dx, dy, beside_band=params.beside_band)
    b_r = np.take_along_axis(
        np.broadcast_to(place_w[None, :, None, :], (*d.shape, 3)), place[..., None], axis=-1
    )[..., 0]
    c = tdbm_proximity(d, b_r, far_w[None, :, None], 1.0, d_t=params.d_t, d_t2=params.d_t2)
    return dt * c.sum(axis=(1, 2)), dt * 50.0 * np.exp(-d).sum(axis=(1, 2))


def best_of(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_kernel() -> None:
    rng = np.random.default_rng(0)
    cands = sample_candidates(x=0, y=5.55, heading=0, speed=25, lane=2, road=ROAD)
    ex, ey = cands.states.x[:, 1:], cands.states.y[:, 1:]
    k, t = ex.shape
    steps = np.arange(1, t + 1) * 0.1
    params = ProximityParams()
    print(f"cost kernel, {k} candidates × N neighbours × {t} steps (best of 200 runs)")
    print(f"{'scene':<34}{'kernel ns/elt':>14}{'+autonovi':>11}{'reference':>11}{'speed-up':>9}")
    for label, n, spread in (
        ("30 neighbours within ±100 m", 30, 100.0),
        ("30 neighbours within ±25 m (dense)", 30, 25.0),
        ("200 neighbours within ±300 m", 200, 300.0),
    ):
        tr = traffic(n, rng, spread)
        nx = tr["x"][:, None] + tr["speed"][:, None] * steps
        ny = np.repeat(tr["y"][:, None], t, axis=1)
        pw, fw = rng.uniform(0, 1, (n, 3)), rng.uniform(0, 1, n)
        kw = {"dt": 0.1, "road": ROAD, "params": params}
        fast = best_of(lambda: proximity_integrals(ex, ey, nx, ny, pw, fw, **kw), 200)  # noqa: B023
        both = best_of(
            lambda: proximity_integrals(ex, ey, nx, ny, pw, fw, f_vehicle=50.0, **kw),  # noqa: B023
            200,
        )
        ref = best_of(lambda: reference_kernel(ex, ey, nx, ny, pw, fw, **kw), 50)  # noqa: B023
        got = proximity_integrals(ex, ey, nx, ny, pw, fw, f_vehicle=50.0, **kw)
        want = reference_kernel(ex, ey, nx, ny, pw, fw, **kw)
        assert np.allclose(got[0], want[0], rtol=1e-4, atol=1e-6), "kernel disagrees"
        assert np.allclose(got[1], want[1], rtol=1e-4, atol=1e-9), "kernel disagrees"
        elems = k * n * t
        print(
            f"{label:<34}{fast * 1e9 / elems:>14.2f}{both * 1e9 / elems:>11.2f}"
            f"{ref * 1e9 / elems:>11.2f}{ref / both:>8.1f}x"
        )


def scene_json(n: int, seed: int = 1) -> dict:  # type: ignore[type-arg]
    rng = np.random.default_rng(seed)
    tr = traffic(3 * n, rng, 100.0)
    keep = np.flatnonzero(np.abs(tr["x"]) > 8)[:n]  # nobody overlapping the ego at t = 0
    return {
        "road": {"lanes": 3, "lane_width": DEFAULT_LANE_WIDTH},
        "ego": {"x": 0, "y": 5.55, "speed": 25, "heading": 0, "lane": 2},
        "neighbors": [
            {
                "id": str(i),
                "x": float(tr["x"][i]),
                "y": float(tr["y"][i]),
                "speed": float(tr["speed"][i]),
                "scores": {
                    "s_tdbm": float(tr["s"][i]),
                    **dict(
                        zip(
                            ("following", "preceding", "adjacent", "far"),
                            map(float, tr["att"][i]),
                            strict=True,
                        )
                    ),
                },
            }
            for i in range(n)
            if keep[i]
        ],
        "model": "paper-2018",
        "cost": "both",
        "horizon_s": 3.0,
        "candidates": None,
    }


def bench_library(body: dict) -> None:  # type: ignore[type-arg]
    nbrs = [
        Neighbor(
            id=b["id"],
            x=b["x"],
            y=b["y"],
            speed=b["speed"],
            scores=NeighborScores.from_mapping(b["scores"]),
        )
        for b in body["neighbors"]
    ]
    scene = Scene(road=PlannerRoad(lanes=3), ego=Ego(x=0, y=5.55, speed=25, lane=2), neighbors=nbrs)
    sec = best_of(lambda: evaluate(scene), 200)
    print(
        f"\nlibrary evaluate(), {len(nbrs)} neighbours, both costs: "
        f"{sec * 1e3:.2f} ms (best of 200)"
    )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bench_http(body: dict, n_requests: int) -> None:  # type: ignore[type-arg]
    import httpx

    from app.db import upgrade

    with tempfile.TemporaryDirectory(prefix="tdbm-bench-") as tmp:
        url = f"sqlite:///{tmp}/bench.db"
        upgrade(url)
        port = free_port()
        env = {**os.environ, "TDBM_DATABASE_URL": url, "TDBM_ADMIN_TOKEN": "bench-" + "x" * 32}
        server = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uvicorn",
                "app.main:create_app",
                "--factory",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                "--log-level",
                "warning",
                "--no-access-log",
            ],
            cwd=REPO,
            env=env,
        )
        try:
            base = f"http://127.0.0.1:{port}"
            with httpx.Client(base_url=base, timeout=10.0) as client:
                for _ in range(100):  # wait for start-up (bounded: 10 s)
                    try:
                        client.get("/docs")
                        break
                    except httpx.TransportError:
                        time.sleep(0.1)
                for _ in range(20):  # warm-up
                    client.post("/api/v1/planner/evaluate", json=body).raise_for_status()
                lat = np.empty(n_requests)
                for i in range(n_requests):
                    t0 = time.perf_counter()
                    r = client.post("/api/v1/planner/evaluate", json=body)
                    lat[i] = time.perf_counter() - t0
                    r.raise_for_status()
        finally:
            server.terminate()
            server.wait(timeout=10)
    p50, p99 = np.percentile(lat * 1e3, [50, 99])
    print(
        f"\nHTTP POST /api/v1/planner/evaluate via uvicorn on loopback, {len(body['neighbors'])} "
        f"neighbours with scores, default candidates, cost both, {n_requests} sequential requests"
    )
    print(
        f"p50 {p50:.2f} ms   p99 {p99:.2f} ms   max {lat.max() * 1e3:.2f} ms   "
        f"(targets: p50 ≤ 5 ms, p99 ≤ 20 ms)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=400, help="HTTP requests to time (≤ 5000)")
    args = ap.parse_args()
    n_req = max(10, min(args.requests, 5000))
    print(f"(load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores)\n")
    bench_kernel()
    body = scene_json(30)
    bench_library(body)
    bench_http(body, n_req)


if __name__ == "__main__":
    main()
