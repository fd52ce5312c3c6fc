"""The benchmark's targets (mfpm_ros.bench.score.check_targets) on constructed results: each
target passes on figures that meet it, fails just past its limit, and names the figures."""
from __future__ import annotations

import copy

import pytest

from mfpm_ros.bench.score import check_targets

ACTIONS = ("Walking", "Sitting")


def method(pa: dict, *, head_visible: dict | None = None, flip_rate: float = 0.0,
           head_err_deg: float | None = 10.0, cold_p50: float | None = 100.0,
           warm_p50: float | None = None) -> dict:
    return {"pa_mpjpe_mm": dict(pa), "pa_mpjpe_head_visible_mm": dict(head_visible or pa),
            "flip_rate": flip_rate, "head_err_deg": head_err_deg,
            "latency_ms": {"cold_p50": cold_p50, "warm_p50": warm_p50}}


def results() -> dict:
    """One setting where every target is met."""
    return {"same-model": {"methods": {
        "smplify": method({"Walking": 60.0, "Sitting": 70.0}, head_err_deg=30.0),
        "mfpm_no_head": method({"Walking": 55.0, "Sitting": 66.0}),
        "mfpm": method({"Walking": 50.0, "Sitting": 65.0}, head_visible={"Walking": 49.0, "Sitting": None},
                       flip_rate=0.01, head_err_deg=20.0, cold_p50=40.0),
        "mfpm_tracking": method({"Walking": 48.0, "Sitting": 64.0}, warm_p50=15.0),
    }}}


def by_target(out: list[dict]) -> dict[str, dict]:
    return {t["target"]: t for t in out}


def test_every_target_met():
    out = by_target(check_targets(results(), ACTIONS))
    assert set(out) == {
        "mfpm PA-MPJPE < smplify on every action",
        "mfpm PA-MPJPE < mfpm_no_head where the head is visible",
        "mfpm flip rate < 2 %", "mfpm head error >= 30 % below smplify",
        "cold p50 <= 50 ms per person (mfpm)", "warm p50 <= 20 ms (mfpm_tracking)"}
    assert all(t["pass"] for t in out.values()), out
    # Actions without a head-visible frame are left out of the head target.
    assert out["mfpm PA-MPJPE < mfpm_no_head where the head is visible"]["actions"] == ["Walking"]


@pytest.mark.parametrize("change, target, figures", [
    # equal is not better
    (lambda m: m["mfpm"]["pa_mpjpe_mm"].update(Sitting=70.0),
     "mfpm PA-MPJPE < smplify on every action", {"Sitting": [70.0, 70.0]}),
    (lambda m: m["mfpm"]["pa_mpjpe_head_visible_mm"].update(Walking=55.0),
     "mfpm PA-MPJPE < mfpm_no_head where the head is visible", {"Walking": [55.0, 55.0]}),
    (lambda m: m["mfpm"].update(flip_rate=0.02), "mfpm flip rate < 2 %", {"mfpm": 0.02}),
    # 30 % below 30 degrees is 21: 21.5 misses it
    (lambda m: m["mfpm"].update(head_err_deg=21.5), "mfpm head error >= 30 % below smplify", None),
    (lambda m: m["mfpm"]["latency_ms"].update(cold_p50=50.5), "cold p50 <= 50 ms per person (mfpm)",
     {"cold_p50": 50.5}),
    (lambda m: m["mfpm_tracking"]["latency_ms"].update(warm_p50=20.1),
     "warm p50 <= 20 ms (mfpm_tracking)", {"warm_p50": 20.1}),
])
def test_each_target_fails_just_past_its_limit(change, target, figures):
    settings = copy.deepcopy(results())
    change(settings["same-model"]["methods"])
    out = by_target(check_targets(settings, ACTIONS))
    failed = [name for name, t in out.items() if not t["pass"]]
    assert failed == [target], out
    if figures is not None:
        assert out[target]["figures"] == figures
    else:
        assert out[target]["figures"]["reduction"] == pytest.approx(1 - 21.5 / 30.0)


def test_targets_at_their_limits_pass():
    settings = copy.deepcopy(results())
    methods = settings["same-model"]["methods"]
    methods["mfpm"].update(head_err_deg=21.0)                  # exactly 30 % below
    methods["mfpm"]["latency_ms"].update(cold_p50=50.0)
    methods["mfpm_tracking"]["latency_ms"].update(warm_p50=20.0)
    methods["mfpm"].update(flip_rate=0.0199)
    assert all(t["pass"] for t in check_targets(settings, ACTIONS))


def test_missing_methods_and_figures_skip_their_targets():
    settings = copy.deepcopy(results())
    methods = settings["same-model"]["methods"]
    del methods["mfpm_no_head"], methods["mfpm_tracking"]
    methods["mfpm"]["latency_ms"]["cold_p50"] = None
    methods["smplify"]["head_err_deg"] = None
    assert [t["target"] for t in check_targets(settings, ACTIONS)] == [
        "mfpm PA-MPJPE < smplify on every action", "mfpm flip rate < 2 %"]
    del methods["smplify"]
    assert check_targets(settings, ACTIONS) == []
