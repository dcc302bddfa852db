"""``bench planning``: the report's keys and that fast and reference paths agree (few runs)."""

import argparse

import pytest

from smallobstacle.benchmarks import planning
from smallobstacle.frame import InputError

STEPS = ["morphology", "destination", "apf", "total"]


def args(*argv):
    parser = argparse.ArgumentParser()
    planning.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_defaults():
    a = args()
    assert (a.runs, a.reference_runs, a.seed) == (200, 10, 0)


def test_report_keys_and_values_on_a_short_run():
    report = planning.run(args("--runs", "5", "--reference-runs", "1"))
    assert report["resolution"] == [640, 480] and report["runs"] == 15
    assert list(report["median_ms"]) == STEPS and report["median_ms"]["total"] > 0
    assert list(report["reference_median_ms"]) == STEPS
    assert report["reference_agrees"] is True  # deterministic: equal plans, every mask
    assert list(report["per_mask"]) == ["corridor", "scattered", "blocked"]
    assert report["per_mask"]["blocked"]["statuses"] == {"blocked": 5}
    # Deterministic: the speedups are the ratios of the medians the report gives.
    fast, ref = report["median_ms"], report["reference_median_ms"]
    assert report["speedup_vs_reference"] == round(ref["total"] / fast["total"], 1)
    assert list(report["speedup_per_step"]) == STEPS[:3]
    for step in STEPS[:3]:
        assert report["speedup_per_step"][step] == round(ref[step] / fast[step], 1)
    # Timing, kept loose so that load cannot flip it: measured speedups are 29x
    # (destination) to 130x (morphology) on the shared 2-core machine, and each fast
    # median pools 15 runs, so more than half of them would have to stall for longer
    # than the reference's whole median (8-34 ms) to bring a ratio under 1.
    assert report["speedup_vs_reference"] > 1
    assert all(v > 1 for v in report["speedup_per_step"].values())
    # The metric block: the same masks planned with the 0.5 m robot on the ground.
    metric = report["metric"]
    assert list(metric) == ["median_ms", "reference_median_ms", "speedup_vs_reference",
                            "reference_agrees", "statuses"]
    assert list(metric["median_ms"]) == STEPS and list(metric["reference_median_ms"]) == STEPS
    assert metric["reference_agrees"] is True
    assert metric["speedup_vs_reference"] == round(
        metric["reference_median_ms"]["total"] / metric["median_ms"]["total"], 1)
    # Deterministic: the timed runs plan seeds 1, 2, 3, 0, 1 of each kind; with the robot
    # 153 px wide at the start, the APF alone oscillates on corridor 1 and 3 and
    # scattered 1 and is blocked on the others (at the start, or when no turn up to
    # 90 deg is free); the route fallback (on cells of 4 px) reaches corridor 2 and
    # scattered 1 and 2, as it does on every pixel.
    assert metric["statuses"] == {"blocked": 8, "oscillating": 3, "reached": 4}
    route = report["route"]
    assert route["route_cell_px"] == 4 and route["masks"] == 64
    assert set(route) == {"route_cell_px", "masks", "configured", "full_resolution",
                          "status_agreement"}
    assert route["status_agreement"] == 1.0  # deterministic: the same statuses on all 64
    assert route["configured"]["p90_ms"] < route["full_resolution"]["p90_ms"]


def test_runs_must_be_positive():
    with pytest.raises(InputError):
        planning.run(args("--runs", "0"))
