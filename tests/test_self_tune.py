"""The ``self-tune`` scenario: ES over cycles finds the gain on the default arm and finds it again
after the arm changes; its summary lists per cycle the cost and the gain, its recording has one
point per cycle of both; the friction change it is tested with."""

import json

import numpy as np
import pytest

from smcspo.orchestrator.experiments import self_tune as st


def _cycle_points(path):
    """``{name: [(step, cycle, value), ...]}`` of the recording's /cycles entities, read with Rerun."""
    import rerun as rr

    reader = rr.chunk.RrdReader(str(path))
    store = reader.recordings()[0]
    out = {}
    for ch in reader.stream(store=store):
        if ch.entity_path.startswith("/cycles/") and not ch.is_static:
            rb = ch.to_record_batch()
            for s, c, v in zip(rb.column("step").to_pylist(), rb.column("cycle").to_pylist(),
                               rb.column("Scalars:scalars").to_pylist()):
                out.setdefault(ch.entity_path.removeprefix("/cycles/"), []).append((s, c, v[0]))
    return {k: sorted(v) for k, v in out.items()}


def test_summary_and_recording_give_per_cycle_cost_and_gain(tmp_path, capsys):
    """Three cycles (9.5 s simulated): the summary's cost and gain per cycle, the same numbers as one
    point per cycle in the recording, at each cycle's last step; the gain climbs from the low start."""
    from smcspo.orchestrator.commands.cli import main

    rrd = tmp_path / "self-tune.rrd"
    rc = main(["run", "self-tune", "--in-process", "--json", "--record", str(rrd)] + sum(
        (["--set", o] for o in st.length_overrides(3)), []))
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    cyc = out["cycles"]
    assert [c["index"] for c in cyc] == [0, 1, 2] and out["cycle_joint"] == 2
    lam = [c["lambda_d_end"] for c in cyc]
    assert lam[:2] == [20.0 - 8.0, 20.0 + 8.0]                     # lambda_d_ini -+ alpha
    assert lam[2] > 50.0                                            # one pair: lambda_hat climbed
    costs = [c["cost"] for c in cyc]
    assert costs[0] > costs[1] > costs[2] > 0.0                     # the higher the gain, the lower the cost
    pts = _cycle_points(rrd)
    assert set(pts) == {"cost", "lambda_d"}
    k0, M = 250, 1500                                               # 0.5 s hold, 3 s cycles at 2 ms
    for name, key in (("cost", "cost"), ("lambda_d", "lambda_d_end")):
        assert [p[0] for p in pts[name]] == [k0 + (c + 1) * M - 1 for c in range(3)]
        assert [p[1] for p in pts[name]] == [1, 2, 3]
        np.testing.assert_allclose([p[2] for p in pts[name]], [c[key] for c in cyc], rtol=1e-12)


def test_cycle_sink_splits_blocks_at_cycle_ends():
    """Blocks of any length, across the start-up hold and cycle ends: one point per completed cycle,
    its mean cost and last gain."""
    from types import SimpleNamespace

    from smcspo.orchestrator.recording.cycles import CycleSink

    class Rec:
        def __init__(self):
            self.points, self.blocks = [], 0

        def log_steps(self, block):
            self.blocks += 1

        def close(self, status="completed"):
            self.status = status

    rec = Rec()
    sink = CycleSink(rec, k0=3, M=4, joint=1)
    cost = np.column_stack([np.zeros(20), np.arange(20.0)])
    lam = np.column_stack([np.zeros(20), 100.0 + np.arange(20.0)])
    rec.log_cycle = lambda c, k, C, l: rec.points.append((c, k, C, l))
    for a, b in ((0, 2), (2, 9), (9, 10), (10, 18)):
        sink.log_steps(SimpleNamespace(k0=a, cost=cost[a:b], lambda_d=lam[a:b]))
    assert rec.blocks == 4
    # cycles: steps 3-6, 7-10, 11-14 complete; 15-17 not (the run stopped there)
    assert rec.points == [(0, 6, 4.5, 106.0), (1, 10, 8.5, 110.0), (2, 14, 12.5, 114.0)]
    sink.close("aborted")
    assert rec.status == "aborted"


def test_friction_change_acts_from_its_time_on_pybullet():
    """friction_scale_after = 2 at t = 0.1 s on the geared arm: the same trajectory up to step 50, then
    the joints lose twice the viscous torque (a joint coasting from a speed slows down faster)."""
    from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant

    def coast(**kw):
        p = PyBulletPlant("kuka_iiwa", dt=0.002, gravity=0.0, options=PyBulletOptions(
            armature=[1.0, 1.0, 0.5, 0.5, 0.2, 0.2, 0.2], viscous=0.5, **kw))
        try:
            s = p.reset(np.zeros(7), np.full(7, 0.5))
            qd = [s.qd]
            for _ in range(100):
                qd.append(p.step(np.zeros(7)).qd)
            return np.array(qd)
        finally:
            p.close()

    a, b = coast(), coast(friction_scale_after=2.0, friction_t_change=0.1)
    np.testing.assert_array_equal(a[:51], b[:51])
    assert np.all(np.abs(b[-1, -1]) < np.abs(a[-1, -1]))
    with pytest.raises(Exception, match="friction_scale_after"):
        PyBulletPlant("kuka_iiwa", dt=0.002, options=PyBulletOptions(friction_scale_after=0.0))


def test_friction_change_on_the_fmu_plant_is_refused_by_name(capsys):
    from smcspo.orchestrator.commands.cli import main

    rc = main(["run", "self-tune", "--plant", "fmu", "--in-process", "--no-record",
               "--set", "plant.friction_scale_after=2.0"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "friction_scale_after" in err and "pybullet" in err


@pytest.mark.slow
def test_es_settles_within_six_cycles_near_the_best_fixed_gain():
    """From lambda_d = 20: in cycles 6-9 every cycle costs within 10 % of the best of the 4-gain fixed
    sweep (ES off; 4-cycle runs, their cycles 2-4: a fixed gain's cycle cost is steady after the first
    cycle), and the settle rule has frozen the gain (9 cycles, 27.5 s simulated)."""
    es = st.es_run(None, cycles=9)
    sw = st.fixed_sweep(st.SWEEP_GAINS, None, cycles=4)
    jd = st.judge(es, sw, st.SETTLED_FROM, sweep_from=2)
    assert jd["ok"], jd
    assert jd["best_gain"] == 150.0 and jd["fixed_mean_costs"][20.0] > 50 * jd["best_cost"]   # 20 is far off
    assert es["cycles"][0]["lambda_d_end"] == 12.0 and es["cycles"][-1]["lambda_d_end"] > 100.0
    # settled and frozen after the pair of cycles 7-8: cycle 9 runs at that pair's lambda_hat moved by less
    # than gamma cycle_settle = 3 1/s, with no dither (not lambda_hat - alpha, 8 1/s below)
    lam = [c["lambda_d_end"] for c in es["cycles"]]
    assert abs(lam[8] - (lam[6] + lam[7]) / 2) < 100.0 * 0.03, lam


@pytest.mark.slow
def test_payload_at_cycle_10_re_arms_es_and_it_settles_again():
    """A 2 kg payload attached at the end of cycle 10: the frozen ES re-arms at the end of cycle 11
    (the cost rose > 25 %), and in cycles 16-17 the cost is within 10 % of the best fixed gain of the
    loaded arm (the 4-gain sweep with the payload attached at the end of cycle 1, its cycles 3-4)."""
    es = st.es_run("payload", cycles=17)
    lam = [c["lambda_d_end"] for c in es["cycles"]]
    assert lam[9] == lam[10], "frozen before the payload"
    assert lam[11] != lam[10], "re-armed after the first loaded cycle"
    assert es["cycles"][10]["cost"] > 1.25 * es["cycles"][9]["cost"]
    sw = st.fixed_sweep(st.SWEEP_GAINS, "payload", cycles=4, after_cycle=1)
    jd = st.judge(es, sw, st.RETUNED_FROM, sweep_from=3)
    assert jd["ok"], jd
