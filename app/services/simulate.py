"""Simulated raters: programs that take the survey over HTTP exactly as a participant's page
does (POST /participants, GET /next until 204, POST /responses), rating each clip from a
model's predicted scores on the clip's features plus Gaussian noise, rounded and clipped to
the scales (−3…3 behaviours, −2…2 attention).

Used by tests, the demo and load tests. The clips' features come from the researcher route
``GET /api/v1/clips``, hence the admin token: a real participant never sees them.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np
import pandas as pd

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_KEYS
from app.models import ATTENTION_RANGE, BEHAVIOR_RANGE

__all__ = ["SimulationError", "SimulationReport", "model_ratings", "simulate_raters"]

MODELS = ("paper-2018",)
#: Transport failures and 5xx answers are retried this many times; resubmitting is safe
#: because POST /responses is idempotent.
RETRIES = 3


class SimulationError(RuntimeError):
    """Raised when the server refuses the simulation (bad token, no clips, unknown model)."""


@dataclass(frozen=True)
class SimulationReport:
    participants: int
    responses: int
    completed: int
    participant_ids: list[str] = field(default_factory=list)


def model_ratings(features: pd.DataFrame, model: str = "paper-2018") -> pd.DataFrame:
    """Noise-free predicted scores per clip (rows as ``features``), columns behaviour+attention.

    Parameters
    ----------
    features : DataFrame of shape (n_clips, 10)
        Raw clip features named by ``FEATURE_KEYS`` (NaN where undefined).
    model : str
        ``"paper-2018"``: the paper's eqs. 6-7 through :func:`analysis.mapping.predict`.
    """
    if model not in MODELS:
        raise SimulationError(f"model must be one of {list(MODELS)}; got {model!r}")
    from analysis.mapping import paper_2018, predict

    prediction = predict(paper_2018(), features)
    return pd.concat([prediction.behavior, prediction.attention], axis=1)


def _to_scales(scores: np.ndarray) -> np.ndarray:
    """Round to the nearest scale point and clip to −3…3 (first six) and −2…2 (last four)."""
    low = np.array([BEHAVIOR_RANGE[0]] * 6 + [ATTENTION_RANGE[0]] * 4)
    high = np.array([BEHAVIOR_RANGE[1]] * 6 + [ATTENTION_RANGE[1]] * 4)
    return np.clip(np.rint(scores), low, high).astype(int)


def _request(client: httpx.Client, method: str, url: str, **kwargs: Any) -> httpx.Response:
    for attempt in range(RETRIES + 1):
        try:
            response = client.request(method, url, **kwargs)
        except httpx.TransportError:
            if attempt == RETRIES:
                raise
            continue
        if response.status_code < 500 or attempt == RETRIES:
            return response
    raise AssertionError("unreachable")


def _fail(response: httpx.Response, what: str) -> SimulationError:
    return SimulationError(f"{what}: HTTP {response.status_code}: {response.text[:500]}")


def _one_participant(
    client: httpx.Client,
    index: int,
    *,
    expected: pd.DataFrame,
    durations: dict[str, float],
    noise: float,
    seed: int,
) -> tuple[str, int, bool]:
    rng = np.random.default_rng([seed, index])
    r = _request(
        client,
        "POST",
        "/api/v1/participants",
        json={"external_id": f"sim-{seed}-{index}", "study_id": "simulated"},
    )
    if r.status_code != 201:
        raise _fail(r, "POST /api/v1/participants")
    created = r.json()
    pid = created["participant_id"]
    auth = {"Authorization": f"Bearer {created['token']}"}
    stored = 0
    for _ in range(created["clips_total"] + 1):
        r = _request(client, "GET", f"/api/v1/participants/{pid}/next", headers=auth)
        if r.status_code == 204:
            break
        if r.status_code != 200:
            raise _fail(r, "GET next")
        clip = r.json()
        scores = expected.loc[clip["clip_id"]].to_numpy(dtype=float)
        ratings = _to_scales(scores + rng.normal(0.0, noise, size=scores.shape))
        body: dict[str, Any] = {
            "participant_id": pid,
            "clip_id": clip["clip_id"],
            "behavior": dict(zip(BEHAVIOR_KEYS, map(int, ratings[:6]), strict=True)),
            "attention": dict(zip(ATTENTION_KEYS, map(int, ratings[6:]), strict=True)),
            "watched_s": float(durations.get(clip["clip_id"], clip["duration_s"])),
        }
        if clip.get("attention_check"):
            body["attention_check"] = clip["attention_check"]["instructed_value"]
        r = _request(client, "POST", "/api/v1/responses", json=body, headers=auth)
        if r.status_code not in (200, 201):
            raise _fail(r, f"POST /api/v1/responses for {clip['clip_id']}")
        stored += 1
    status = _request(client, "GET", f"/api/v1/participants/{pid}", headers=auth).json()
    return pid, stored, bool(status["completed"])


def simulate_raters(
    url: str,
    participants: int,
    *,
    admin_token: str,
    model: str = "paper-2018",
    noise: float = 0.5,
    seed: int = 0,
    workers: int = 4,
    client_factory: Callable[[str], httpx.Client] | None = None,
) -> SimulationReport:
    """Run ``participants`` simulated raters against the app at ``url``.

    Parameters
    ----------
    url : str
        Base URL of the app, e.g. ``http://127.0.0.1:8000``.
    participants : int
        How many raters; each takes the whole survey.
    admin_token : str
        Researcher token, to read the clips' features from ``GET /api/v1/clips``.
    model : str
        Rating model, ``"paper-2018"``.
    noise : float
        Standard deviation of the Gaussian noise added to each predicted score [scale points].
    seed : int
        Participant ``i`` draws its noise from ``default_rng([seed, i])``: reproducible runs.
    workers : int
        Raters taking the survey at the same time (threads).
    client_factory : callable, optional
        Builds the HTTP client from ``url`` (tests pass their own); default ``httpx.Client``.
    """
    if participants < 1:
        raise SimulationError(f"participants must be >= 1; got {participants}")
    if noise < 0:
        raise SimulationError(f"noise must be >= 0; got {noise}")
    factory = client_factory or (lambda base: httpx.Client(base_url=base, timeout=60.0))
    with factory(url) as client:
        r = _request(
            client, "GET", "/api/v1/clips", headers={"Authorization": f"Bearer {admin_token}"}
        )
        if r.status_code != 200:
            raise _fail(r, "GET /api/v1/clips (is the admin token right?)")
        clips = r.json()
        if not clips:
            raise SimulationError("the server has no clips; import some first")
        features = pd.DataFrame(
            [
                {
                    k: (np.nan if c["features"].get(k) is None else c["features"][k])
                    for k in FEATURE_KEYS
                }
                for c in clips
            ],
            index=[c["clip_id"] for c in clips],
        )
        expected = model_ratings(features, model)
        durations = {c["clip_id"]: float(c["duration_s"]) for c in clips}

        def run(i: int) -> tuple[str, int, bool]:
            return _one_participant(
                client, i, expected=expected, durations=durations, noise=noise, seed=seed
            )

        with ThreadPoolExecutor(max_workers=max(1, min(workers, participants))) as pool:
            results = list(pool.map(run, range(participants)))
    return SimulationReport(
        participants=participants,
        responses=sum(n for _, n, _ in results),
        completed=sum(done for _, _, done in results),
        participant_ids=[pid for pid, _, _ in results],
    )
