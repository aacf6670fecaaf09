"""Issue 18's fuzz test: 300 seeded configs (and 30 raw files) through what a user runs without rendering, the
config reader and the predict stage, each in a child process with a 10 s and 2 GB limit. Every one must end in a
prediction with finite, non-negative sigmas or in a clean refusal (tests/config_fuzz.py says which is which).
~15 s on the 2-core reference machine; benchmarks/bench_fuzz.py runs 2,000."""

from __future__ import annotations

import collections
import time

from pipeline.config import parse_config
from pipeline.stages import predict

from .config_fuzz import (
    MUTATIONS,
    check_outputs,
    describe,
    fuzz_config,
    fuzz_configs,
    fuzz_texts,
    run_fuzz,
)

SEED = 18  # the number; any seed must pass (benchmarks/bench_fuzz.py --seed)
N_CONFIGS = 300
N_TEXTS = 30


def test_fuzzed_configs_are_predicted_or_refused_cleanly(tmp_path):
    items = fuzz_configs(SEED, N_CONFIGS) + fuzz_texts(SEED, N_TEXTS)
    t0 = time.perf_counter()
    outcomes = run_fuzz(items, dump_dir=tmp_path)
    elapsed = time.perf_counter() - t0
    bad = [o for o in outcomes if o.kind not in ("accepted", "refused")]
    assert not bad, f"{len(bad)} of {len(items)} fuzzed configs failed:\n\n" + describe(bad)
    kinds = collections.Counter(o.kind for o in outcomes)
    classes = collections.Counter(o.error_class for o in outcomes if o.kind == "refused")
    print(
        f"{len(items)} items in {elapsed:.1f} s: {dict(kinds)}, refused by {dict(classes)}, slowest "
        f"{max(o.seconds for o in outcomes):.2f} s, max RSS {max(o.max_rss_mb for o in outcomes):.0f} MB"
    )
    # both sides are exercised in numbers: configs predicted, refused at load, and cases failed alone
    assert kinds["accepted"] >= N_CONFIGS // 4 and kinds["refused"] >= N_CONFIGS // 4, kinds
    assert classes["ConfigError"] >= N_CONFIGS // 4 and classes["CasesFailed"] >= 1, classes
    # every mutation of the generator was drawn
    drawn = {name for i in range(N_CONFIGS) for name in fuzz_config(SEED, i)[1]}
    assert drawn == set(MUTATIONS)


def test_the_generator_is_deterministic():
    assert fuzz_configs(5, 40) == fuzz_configs(5, 40)
    assert fuzz_texts(5, 20) == fuzz_texts(5, 20)
    assert fuzz_configs(5, 40)[17] == fuzz_config(5, 17)[0]  # config i from (seed, i) alone: reproducible by index
    assert fuzz_configs(5, 40) != fuzz_configs(6, 40)


def test_the_harness_reports_a_run_past_its_time_and_a_resident_set_over_its_limit(tmp_path):
    """A valid config at a million trials takes minutes: the harness stops it at its limit and says so; a limit
    below the child's own resident set flags every config."""
    slow = {
        "simulation": {"trials": 1_000_000},
        "cases": [
            {
                "name": "slow",
                "camera": "C-120",
                "stations": [{"position_m": [11.4, 20, 2]}, {"position_m": [12.6, 20, 2]}],
            }
        ],
    }
    (outcome,) = run_fuzz([slow], timeout_s=1.0, dump_dir=tmp_path)
    assert outcome.kind == "timeout" and "reproduce: python -m pipeline predict" in outcome.detail
    assert (tmp_path / "fuzz-0.yaml").is_file()
    small = dict(slow, simulation={"trials": 10})
    (outcome,) = run_fuzz([small], max_rss_mb=20.0)
    assert outcome.kind == "memory" and "resident set" in outcome.detail


def test_the_harness_reports_a_traceback_and_a_refusal():
    """An item that is not even YAML-writable ends in a Python exception (a traceback); a bad camera name in a
    clean ConfigError."""
    unwritable = {"cases": 1j}  # yaml.safe_dump has no representation for complex numbers
    bad_camera = {
        "cases": [{"name": "a", "camera": "C-12", "stations": [{"position_m": [0, 9, 0]}, {"position_m": [1, 9, 0]}]}]
    }
    tb, refused = run_fuzz([unwritable, bad_camera])
    assert tb.kind == "traceback" and tb.error_class == "RepresenterError" and "Traceback" in tb.detail
    assert refused.kind == "refused" and refused.error_class == "ConfigError" and "C-12" in refused.message


def test_the_output_check_flags_non_finite_and_negative_sigmas(tmp_path):
    (tmp_path / "comparison.csv").write_text(
        "case,camera,n_plane1,present_X_mm,simulation_se_Y_mm,paper_sim_Z_mm,centre_distance_m,sigma_image_um\n"
        "a,C-120,3,1.5,,0.1,20.0,0\n"
        "b,C-120,x,inf,-0.2,nan,0,1\n"
    )
    (tmp_path / "visibility.csv").write_text(
        "case,plane,n_covered,measurable_covariance_X_mm\na,1,3,0.5\nb,1,3,\nb,1,2,-1e-9\n"
    )
    problems = check_outputs(tmp_path, ["a", "b"], 1)
    assert sorted(problems) == sorted(
        [
            "comparison.csv: case b: n_plane1 = 'x' is not a count",
            "comparison.csv: case b: present_X_mm = inf",
            "comparison.csv: case b: simulation_se_Y_mm = -0.2",
            "comparison.csv: case b: paper_sim_Z_mm = nan",
            "comparison.csv: case b: centre_distance_m = 0",
            "visibility.csv: case b: measurable_covariance_X_mm = -1e-9",
        ]
    )
    assert check_outputs(tmp_path, ["a"], 1)[0].startswith("comparison.csv: cases ['a', 'b'], expected ['a']")


def test_a_published_proposed_sigma_below_the_printed_rounding_is_reported(tmp_path):
    """The report explains a proposed-model difference by the Yc the printed sigma_Y implies, over its rounding
    (+-0.05 mm): a printed 0.04 mm must not end the report in a traceback."""
    data = {
        "simulation": {"trials": 4},
        "cases": [
            {
                "name": "a",
                "camera": "C-120",
                "stations": [{"position_m": [11.4, 20, 2]}, {"position_m": [12.6, 20, 2]}],
                "published": {"pro_mm": [0.04, 0.04, 0.04]},
            }
        ],
    }
    predict.main(parse_config(data), tmp_path / "run", show_progress=False)
    assert "implies Yc" in (tmp_path / "run" / "report.md").read_text()
