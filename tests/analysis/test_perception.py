"""The perception model of style-perceiving raters, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from analysis.simulation import SAMPLE_TRAFFIC_TYPES, read_driver_types
from analysis.simulation.perception import (
    RATING_KEYS,
    PerceptionModel,
    Rater,
    answer,
    draw_raters,
    expected_ratings,
    latent_style,
)


def _row(vid: int, kind: str, **params: float) -> dict[str, object]:
    nominal = {
        "aggressive": dict(tau=0.6, sigma=0.2, speed_factor_drawn=1.25, weave_amplitude_m=0.0),
        "careful": dict(tau=1.0, sigma=0.3, speed_factor_drawn=1.0, weave_amplitude_m=0.0),
        "timid": dict(tau=2.0, sigma=0.2, speed_factor_drawn=0.75, weave_amplitude_m=0.0),
        "weaving": dict(tau=1.2, sigma=0.5, speed_factor_drawn=1.0, weave_amplitude_m=0.7),
        "tailgater": dict(tau=0.3, sigma=0.2, speed_factor_drawn=1.15, weave_amplitude_m=0.0),
        "cutter": dict(tau=0.6, sigma=0.2, speed_factor_drawn=1.2, weave_amplitude_m=0.0),
        "brake_checker": dict(tau=0.8, sigma=0.4, speed_factor_drawn=1.05, weave_amplitude_m=0.0),
        "lane_switcher": dict(tau=1.0, sigma=0.4, speed_factor_drawn=0.9, weave_amplitude_m=0.0),
    }[kind]
    return {"vehicle_id": vid, "driver_type": kind, **nominal, **params}


def test_nominal_drivers_have_their_types_base_style() -> None:
    model = PerceptionModel()
    types = pd.DataFrame([_row(i, k) for i, k in enumerate(model.base_style)])
    style = latent_style(types, model)
    for i, kind in enumerate(model.base_style):
        assert tuple(style.loc[i]) == pytest.approx(model.base_style[kind], abs=1e-12)


def test_parameters_shift_the_style_by_the_stated_rule() -> None:
    types = pd.DataFrame(
        [
            _row(1, "careful", tau=0.5),  # half the headway: + ln 2
            _row(2, "careful", speed_factor_drawn=1.1),  # +0.1 speed factor: + k_speed
            _row(3, "weaving", weave_amplitude_m=1.4),  # +0.7 m weave: + k_weave
            _row(4, "timid", sigma=0.7),  # +0.5 imperfection: + 0.5 k_sigma
        ]
    )
    style = latent_style(types)
    base = PerceptionModel().base_style
    assert style.loc[1, "aggression"] == pytest.approx(base["careful"][0] + math.log(2.0))
    assert style.loc[2, "aggression"] == pytest.approx(base["careful"][0] + 0.4)
    assert style.loc[3, "erratic"] == pytest.approx(base["weaving"][1] + 0.8)
    assert style.loc[4, "erratic"] == pytest.approx(base["timid"][1] + 0.5)
    assert style.loc[1, "erratic"] == pytest.approx(base["careful"][1])


def test_expected_ratings_are_the_stated_linear_read_out() -> None:
    model = PerceptionModel()
    types = pd.DataFrame([_row(7, "aggressive")])
    got = expected_ratings(types, model).loc[7]
    a, e = model.base_style["aggressive"]
    for key in RATING_KEYS:
        c, wa, we = model.loadings[key]
        assert got[key] == pytest.approx(c + wa * a + we * e)


def test_types_of_the_sample_traffic_are_perceived_in_the_expected_order() -> None:
    ratings = expected_ratings(read_driver_types(SAMPLE_TRAFFIC_TYPES))
    kinds = read_driver_types(SAMPLE_TRAFFIC_TYPES).set_index("vehicle_id")["driver_type"]
    by_type = ratings.groupby(kinds.reindex(ratings.index).to_numpy()).mean()
    order = by_type["aggressive"].sort_values(ascending=False).index.tolist()
    assert order[0] == "aggressive" and order[-1] == "timid"
    assert by_type["timid"].idxmax() == "timid"
    risky, calm = ["aggressive", "weaving"], ["careful", "timid"]
    assert by_type.loc[risky, "reckless"].min() > by_type.loc[calm, "reckless"].max()
    assert by_type["careful"].idxmax() in ("careful", "timid")
    assert by_type["preceding"].idxmax() == "aggressive"  # a pusher behind you
    assert by_type["adjacent"].idxmax() == "weaving"  # a weaver beside you


def test_an_attentive_rater_without_noise_or_bias_gives_the_rounded_clipped_expectation() -> None:
    model = PerceptionModel(noise_sd=0.0)
    rater = Rater(index=0, inattentive=False, behavior_bias=0.0, attention_bias=0.0, scale_use=1.0)
    expected = np.array([3.6, -3.4, 0.4, -0.6, 2.5, -2.5, 2.7, -0.4, 1.6, -2.2])
    got, check = answer(rater, expected, np.random.default_rng(0), instructed_value=2, model=model)
    # np.rint rounds half to even: 2.5 -> 2, -2.5 -> -2
    assert got.tolist() == [3, -3, 0, -1, 2, -2, 2, 0, 2, -2]
    assert check == 2


def test_bias_and_scale_use_act_before_rounding() -> None:
    model = PerceptionModel(noise_sd=0.0)
    rater = Rater(index=0, inattentive=False, behavior_bias=0.6, attention_bias=-0.6, scale_use=2.0)
    got, _ = answer(rater, np.full(10, 0.5), np.random.default_rng(0), model=model)
    assert got.tolist() == [2] * 6 + [0] * 4  # 2·0.5 + 0.6 = 1.6; 2·0.5 − 0.6 = 0.4


def test_inattentive_raters_answer_at_random_and_fail_checks_at_the_stated_rate() -> None:
    model = PerceptionModel()
    rater = Rater(index=0, inattentive=True, behavior_bias=0.0, attention_bias=0.0, scale_use=1.0)
    rng = np.random.default_rng(5)
    draws = [answer(rater, np.zeros(10), rng, instructed_value=3, model=model) for _ in range(4000)]
    values = np.array([d[0] for d in draws])
    assert values[:, :6].min() == -3 and values[:, :6].max() == 3
    assert values[:, 6:].min() == -2 and values[:, 6:].max() == 2
    assert abs(values[:, 0].mean()) < 0.1  # uniform on −3…3: mean 0, sd 2 → se 0.03
    failed = np.mean([d[1] != 3 for d in draws])
    assert failed == pytest.approx(model.inattentive_check_fail, abs=0.03)


def test_raters_are_seeded_per_index_and_the_inattentive_share_holds() -> None:
    few = draw_raters(5, seed=3)
    many = draw_raters(6000, seed=3)
    assert many[:5] == few
    assert np.mean([r.inattentive for r in many]) == pytest.approx(0.1, abs=0.012)
    assert np.std([r.behavior_bias for r in many]) == pytest.approx(0.3, rel=0.05)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda t: t.drop(columns="tau"), "lacks the columns ['tau']"),
        (lambda t: t.assign(driver_type="reckless"), "no perceived style for driver types"),
        (lambda t: t.assign(tau=float("nan")), "tau of vehicle 1 is not a finite number"),
    ],
)
def test_bad_types_tables_get_clear_errors(change, message) -> None:  # type: ignore[no-untyped-def]
    types = pd.DataFrame([_row(1, "careful")])
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        latent_style(change(types))
