"""Simulated raters: programs that take the survey over HTTP exactly as a participant's page
does (POST /participants, GET /next until 204, POST /responses). Where their answers come from
(``answer_from``):

- ``"model"``: a feature model's predicted scores on the clip's features plus Gaussian noise,
  rounded and clipped to the scales (−3…3 behaviours, −2…2 attention). Such raters can only
  confirm the model; they test that a fit *recovers* it.
- ``"type"``: the ground truth of the clip's target car, its SUMO driver type and parameters
  (``*.types.csv``), through the perception model of :mod:`analysis.simulation.perception`,
  with heterogeneous raters (bias, scale use, noise, inattentive raters who fail the attention
  checks). This mode never reads a feature or a feature model: it tests whether the features
  carry what the (simulated) raters react to.

Used by tests, the demo, ``tdbm study simulate`` and load tests. The clips' features (model
mode) and their target vehicles (type mode) come from the researcher route
``GET /api/v1/clips``, hence the admin token: a real participant never sees them.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import httpx
import numpy as np
import pandas as pd

from analysis.errors import RaterSimulationError
from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_KEYS, RATING_KEYS, RATING_RANGES

if TYPE_CHECKING:
    from analysis.simulation.perception import PerceptionModel

__all__ = [
    "ANSWER_FROM",
    "RaterSimulationError",
    "answer_seed",
    "SimulationReport",
    "model_ratings",
    "simulate_raters",
]

MODELS = ("paper-2018",)
#: Where simulated answers come from (module docstring).
ANSWER_FROM = ("model", "type")
#: Transport failures and 5xx answers are retried this many times; resubmitting is safe
#: because POST /responses is idempotent.
RETRIES = 3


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
        raise RaterSimulationError(f"model must be one of {list(MODELS)}; got {model!r}")
    from analysis.mapping import paper_2018, predict

    prediction = predict(paper_2018(), features)
    return pd.concat([prediction.behavior, prediction.attention], axis=1)


def _to_scales(scores: np.ndarray) -> np.ndarray:
    """Round to the nearest scale point and clip to each key's scale (analysis.keys), the
    columns in :data:`~analysis.keys.RATING_KEYS` order: −3…3 (first six), −2…2 (last four)."""
    low = np.array([RATING_RANGES[k][0] for k in RATING_KEYS])
    high = np.array([RATING_RANGES[k][1] for k in RATING_KEYS])
    return np.clip(np.rint(scores), low, high).astype(int)


def _request(client: httpx.Client, method: str, url: str, **kwargs: Any) -> httpx.Response:
    for attempt in range(RETRIES + 1):
        try:
            response = client.request(method, url, **kwargs)
        except httpx.TransportError:
            if attempt == RETRIES:
                raise
            continue
        if response.status_code == 429 and attempt < RETRIES:
            # Every simulated rater comes from this one address: over the server's creation
            # limit, wait as a well-behaved client would, then go on.
            time.sleep(min(float(response.headers.get("retry-after", "1")), 60.0))
            continue
        if response.status_code < 500 or attempt == RETRIES:
            return response
    raise AssertionError("unreachable")


def _fail(response: httpx.Response, what: str) -> RaterSimulationError:
    return RaterSimulationError(f"{what}: HTTP {response.status_code}: {response.text[:500]}")


#: answers(participant index, clip id, instructed check value or None) -> (10 ratings, check)
AnswerFn = Callable[[int, str, "int | None"], tuple[np.ndarray, "int | None"]]


def _one_participant(
    client: httpx.Client,
    index: int,
    *,
    answers: AnswerFn,
    durations: dict[str, float],
    seed: int,
) -> tuple[str, int, bool]:
    r = _request(
        client,
        "POST",
        "/api/v1/participants",
        # The session id makes a repeated run (or a retried request) resume this rater instead
        # of being refused: one platform id is one participant.
        json={
            "external_id": f"sim-{seed}-{index}",
            "study_id": "simulated",
            "session_id": f"sim-{seed}-{index}",
        },
    )
    if r.status_code not in (200, 201):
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
        check = clip.get("attention_check")
        ratings, check_answer = answers(
            index, clip["clip_id"], None if not check else int(check["instructed_value"])
        )
        body: dict[str, Any] = {
            "participant_id": pid,
            "clip_id": clip["clip_id"],
            "behavior": dict(zip(BEHAVIOR_KEYS, map(int, ratings[:6]), strict=True)),
            "attention": dict(zip(ATTENTION_KEYS, map(int, ratings[6:]), strict=True)),
            "watched_s": float(durations.get(clip["clip_id"], clip["duration_s"])),
        }
        if check_answer is not None:
            body["attention_check"] = check_answer
        r = _request(client, "POST", "/api/v1/responses", json=body, headers=auth)
        if r.status_code not in (200, 201):
            raise _fail(r, f"POST /api/v1/responses for {clip['clip_id']}")
        stored += 1
    status = _request(client, "GET", f"/api/v1/participants/{pid}", headers=auth).json()
    return pid, stored, bool(status["completed"])


def _model_answers(clips: list[dict[str, Any]], model: str, noise: float, seed: int) -> AnswerFn:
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
    streams: dict[int, np.random.Generator] = {}

    def answers(index: int, clip_id: str, instructed: int | None) -> tuple[np.ndarray, int | None]:
        # one stream per participant, drawn in the order the server hands out its clips
        rng = streams.setdefault(index, np.random.default_rng([seed, index]))
        scores = expected.loc[clip_id].to_numpy(dtype=float)
        return _to_scales(scores + rng.normal(0.0, noise, size=scores.shape)), instructed

    return answers


def answer_seed(seed: int, index: int, clip_id: str) -> list[int]:
    """Seed of rater ``index``'s answer to ``clip_id`` in type mode (stable across runs)."""
    return [seed, index, 1, zlib.crc32(clip_id.encode())]


def _type_answers(
    clips: list[dict[str, Any]],
    types: pd.DataFrame,
    perception: PerceptionModel | None,
    participants: int,
    seed: int,
) -> AnswerFn:
    from analysis.simulation.perception import (
        PerceptionModel,
        answer,
        draw_raters,
        expected_ratings,
    )

    # A table the perception model refuses (a ValueError) is the run's error, named as such.
    try:
        perception = perception or PerceptionModel()
        expected = expected_ratings(types, perception)
        targets: dict[str, int] = {}
        for c in clips:
            vid = int(c["vehicle_id"])
            if vid not in expected.index:
                raise RaterSimulationError(
                    f"clip {c['clip_id']!r}: its target vehicle {vid} (source {c['source']!r}) is "
                    "not in the driver-types table; pass the .types.csv of the clips' traffic"
                )
            targets[c["clip_id"]] = vid
        raters = draw_raters(participants, seed=seed, model=perception)
    except ValueError as exc:
        raise RaterSimulationError(f"driver types: {exc}") from None

    def answers(index: int, clip_id: str, instructed: int | None) -> tuple[np.ndarray, int | None]:
        # A stream per (rater, clip): the answer to a clip does not depend on which clips the
        # server handed out before it, so runs compare pair by pair.
        rng = np.random.default_rng(answer_seed(seed, index, clip_id))
        row = expected.loc[targets[clip_id]].to_numpy(dtype=float)
        return answer(raters[index], row, rng, instructed_value=instructed, model=perception)

    return answers


def _check_arguments(
    participants: int, answer_from: str, noise: float, types: pd.DataFrame | None
) -> None:
    """Raise :class:`RaterSimulationError` for arguments no simulation can run with."""
    if participants < 1:
        raise RaterSimulationError(f"participants must be >= 1; got {participants}")
    if answer_from not in ANSWER_FROM:
        raise RaterSimulationError(
            f"answer_from must be one of {list(ANSWER_FROM)}; got {answer_from!r}"
        )
    if noise < 0:
        raise RaterSimulationError(f"noise must be >= 0; got {noise}")
    if answer_from == "type" and types is None:
        raise RaterSimulationError("answer_from='type' needs the driver-types table of the clips")


def simulate_raters(
    url: str,
    participants: int,
    *,
    admin_token: str,
    answer_from: str = "model",
    model: str = "paper-2018",
    noise: float = 0.5,
    types: pd.DataFrame | None = None,
    perception: PerceptionModel | None = None,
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
        Researcher token, to read the clips from ``GET /api/v1/clips``.
    answer_from : {"model", "type"}
        Where answers come from (module docstring).
    model : str
        ``answer_from="model"``: the rating model, ``"paper-2018"``.
    noise : float
        ``answer_from="model"``: standard deviation of the Gaussian noise added to each
        predicted score [scale points]. (Type mode takes its noise from ``perception``.)
    types : DataFrame
        ``answer_from="type"``: the ``*.types.csv`` table of the clips' traffic
        (:func:`analysis.simulation.read_driver_types`); clips are matched by ``vehicle_id``.
    perception : PerceptionModel, optional
        ``answer_from="type"``: the perception model; its defaults otherwise.
    seed : int
        Participant ``i`` draws from streams seeded by ``[seed, i, ...]``: reproducible runs.
    workers : int
        Raters taking the survey at the same time (threads).
    client_factory : callable, optional
        Builds the HTTP client from ``url`` (tests pass their own); default ``httpx.Client``.
    """
    _check_arguments(participants, answer_from, noise, types)
    factory = client_factory or (lambda base: httpx.Client(base_url=base, timeout=60.0))
    with factory(url) as client:
        r = _request(
            client, "GET", "/api/v1/clips", headers={"Authorization": f"Bearer {admin_token}"}
        )
        if r.status_code != 200:
            raise _fail(r, "GET /api/v1/clips (is the admin token right?)")
        clips = r.json()
        if not clips:
            raise RaterSimulationError("the server has no clips; import some first")
        if answer_from == "model":
            answers = _model_answers(clips, model, noise, seed)
        else:
            assert types is not None  # _check_arguments
            answers = _type_answers(clips, types, perception, participants, seed)
        durations = {c["clip_id"]: float(c["duration_s"]) for c in clips}

        def run(i: int) -> tuple[str, int, bool]:
            return _one_participant(client, i, answers=answers, durations=durations, seed=seed)

        with ThreadPoolExecutor(max_workers=max(1, min(workers, participants))) as pool:
            results = list(pool.map(run, range(participants)))
    return SimulationReport(
        participants=participants,
        responses=sum(n for _, n, _ in results),
        completed=sum(done for _, _, done in results),
        participant_ids=[pid for pid, _, _ in results],
    )
