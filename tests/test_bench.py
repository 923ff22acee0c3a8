"""`smcspo bench` runs end to end and reports every figure the lock-step issue asks for.

A smoke test of the benchmark's plumbing (tiny run, no speed asserted: speeds
are measured by `smcspo bench`, never asserted in tests).
"""

import json
import math
import subprocess
import sys


SPREAD_FIGURES = ("pingpong_steps_per_s", "pingpong_round_trip_us", "pingpong_codec_round_trip_us",
                  "plant_step_us", "controller_step_us", "inprocess_steps_per_s", "inprocess_messages_steps_per_s",
                  "distributed_steps_per_s", "distributed_recording_steps_per_s", "floor_steps_per_s",
                  "inprocess_fmu_steps_per_s", "fmpy_loop_steps_per_s")


def test_bench_json_has_every_figure_and_consistent_ratios():
    proc = subprocess.run([sys.executable, "-P", "-m", "smcspo", "bench", "--json", "--duration", "0.4",
                           "--round-trips", "100", "--repeats", "2", "--peers-duration", "0.4", "--profile"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout)
    assert r["repeats"] == 2
    for key in SPREAD_FIGURES:  # each figure over its repeats
        f = r[key]
        assert set(f) == {"min", "median", "max"}, key
        assert all(math.isfinite(v) and v > 0 for v in f.values()), key
        assert f["min"] <= f["median"] <= f["max"], key
    med = {k: r[k]["median"] for k in SPREAD_FIGURES}
    for key in ("ideal_steps_per_s", "ideal_codec_steps_per_s", "compute_bound_steps_per_s"):
        assert math.isfinite(r[key]) and r[key] > 0, key
    assert r["pingpong_payload"] == "raw"
    assert (r["sample_bytes"], r["command_bytes"]) == (48 + 24 * 7, 48 + 120 * 7)
    assert r["steps_per_run"] == 200 and r["trajectory_sha256_equal"] is True
    # the ideal is what its definition says, from the medians of the same run; ratios of medians
    ideal = 1e6 / (med["pingpong_round_trip_us"] + med["plant_step_us"] + med["controller_step_us"])
    assert math.isclose(r["ideal_steps_per_s"], ideal, rel_tol=1e-12)
    assert math.isclose(r["ratio_distributed_to_ideal"], med["distributed_steps_per_s"] / ideal, rel_tol=1e-12)
    assert math.isclose(r["ratio_distributed_to_floor"], med["distributed_steps_per_s"] / med["floor_steps_per_s"],
                        rel_tol=1e-12)
    assert math.isclose(r["ratio_pingpong_codec_to_raw"],
                        med["pingpong_codec_round_trip_us"] / med["pingpong_round_trip_us"], rel_tol=1e-12)
    # the codec's cost per message: the larger of SAMPLE's and COMMAND's (encode, decode, validate)
    assert r["codec_n_joints"] == 7
    assert 0 < r["codec_sample_us"] and 0 < r["codec_command_us"]
    assert r["codec_us"] == max(r["codec_sample_us"], r["codec_command_us"])
    assert r["codec_command_from_arrays_us"] > 0 and r["codec_full_decode_us"] > 0
    # which codec served, and the Python reference beside it
    from smcspo.orchestrator.runtime import protocol_native
    assert r["codec_impl"] == protocol_native.status()
    assert r["codec_python_us"] == max(r["codec_python_sample_us"], r["codec_python_command_us"]) > 0
    compute = 1e6 / (med["plant_step_us"] + med["controller_step_us"])
    assert math.isclose(r["ratio_inprocess_to_compute_bound"], med["inprocess_steps_per_s"] / compute, rel_tol=1e-12)
    assert math.isclose(r["ratio_inprocess_fmu_to_fmpy_loop"],
                        med["inprocess_fmu_steps_per_s"] / med["fmpy_loop_steps_per_s"], rel_tol=1e-12)
    # the plain fmpy loop over our two FMUs computes our run's trajectory
    assert r["fmpy_loop_trajectory_equal"] is True
    if r["libcosim_steps_per_s"] is None:  # libcosimpy not installed (the bench extra)
        assert r["ratio_inprocess_fmu_to_libcosim"] is None and "libcosim_note" in r
    else:
        assert math.isclose(r["ratio_inprocess_fmu_to_libcosim"],
                            med["inprocess_fmu_steps_per_s"] / r["libcosim_steps_per_s"]["median"], rel_tol=1e-12)
    for mode in ("inprocess", "distributed"):  # one step broken into its parts, which add up
        p = r["profile"][mode]
        parts = ("transport_us", "decode_validate_us", "controller_us", "plant_us", "recording_us",
                 "orchestrator_us")
        assert all(math.isfinite(p[k]) for k in parts + ("total_us",)), mode
        if mode == "inprocess":
            assert p["transport_us"] == 0.0 and p["controller_us"] > 0 and p["plant_us"] > 0
            assert math.isclose(sum(p[k] for k in parts), p["total_us"], rel_tol=1e-9) or p["orchestrator_us"] == 0
    assert math.isclose(sum(r["profile"]["distributed"][k] for k in parts),
                        r["profile"]["distributed"]["total_us"], rel_tol=1e-9)
    assert "floor_error" not in r and "peers_error" not in r
    assert math.isfinite(r["distributed_secure_steps_per_s"]) and r["distributed_secure_steps_per_s"] > 0
    pairs = sorted(s / i for s, i in zip(r["secure_runs_steps_per_s"], r["insecure_runs_steps_per_s"]))
    assert len(pairs) == 3 and math.isclose(r["ratio_secure_to_insecure"], pairs[1], rel_tol=1e-12)
    # both ends of the ping-pong sit where `smcspo run` puts the plant and the controller
    from smcspo.orchestrator.runtime.cpus import bench_cpus
    from smcspo.orchestrator.runtime.scenario import load_scenario

    assert r["pingpong_cpus"] == bench_cpus(load_scenario("default"))


CYCLICTEST_OUTPUT = """\
# /dev/cpu_dma_latency set to 0us
000150 000012
000201 000003
000999 000001
# Total: 000001000
# Min Latencies: 00006
# Avg Latencies: 00015
# Max Latencies: 01232
# Histogram Overflows: 00002
# Histogram Overflow at cycle number:
# Thread 0: 00017 00412
"""


def test_cyclictest_figures_are_read_from_its_summary_and_histogram():
    from smcspo.orchestrator.bench.cyclictest import parse

    r = parse(CYCLICTEST_OUTPUT)
    assert r == {"samples": 1000, "min_latency_us": 6, "avg_latency_us": 15, "max_latency_us": 1232,
                 "over_1ms": 2, "over_200us": 3 + 1 + 2}
    assert parse("cyclictest: unknown option") == {}


def test_cyclictest_absent_is_a_note_not_an_error(monkeypatch):
    from smcspo.orchestrator.bench import cyclictest

    monkeypatch.setattr(cyclictest.shutil, "which", lambda name: None)
    r = cyclictest.run(1.0, 0.002)
    assert set(r) == {"skipped"} and "rt-tests" in r["skipped"]
