"""``kernel = "native"``: the controller FMU's C core (smcspo_core.c) through ctypes.

What is asserted, and why the tolerance is zero: the C core follows the modular
numpy kernel operation for operation (same closed forms, same evaluation order,
IEEE double, no FMA contraction, no fast-math), so on the same inputs the two
must give the same bits, not just close numbers: ``assert_array_equal`` on every
output of every step of 1500-step closed loops (ES moving, saturation, all four
costs, ES per joint and shared, degrees and Hz units, ES off, a TISE clock that
does not start at 0, 9 joints, cost windows of N > 1 samples: ``WindowedCost``
sums the window in the C core's order).
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.controller import native
from smcspo.controller.adaptive import AdaptiveController, ControllerConfig
from smcspo.common.errors import ParameterError, SmcspoError

FIELDS = ("tau", "tau_cmd", "saturated", "lambda_d", "lambda_hat", "cost", "cost_hp",
          "xhat1", "xhat2", "xhat3", "psi_hat", "s_hat")
J7 = [2.0, 2.5, 0.8, 0.6, 0.2, 0.1, 0.05]
SAT7 = [3.0, 3.0, 2.0, 1.0, 0.5, 0.3, 0.2]

pytestmark = pytest.mark.skipif(native.availability(7) is not None,
                                reason=f"native kernel not available: {native.availability(7)}")


def _reference(t, n):
    w = 1.0 + 0.5 * np.arange(n)
    a = 0.4 / (1.0 + 0.2 * np.arange(n))
    return a * np.sin(w * t), a * w * np.cos(w * t), -a * w * w * np.sin(w * t)


class _Plant:
    """A coupled synthetic plant (model error, gravity-like sin(q), velocity coupling), seeded."""

    def __init__(self, config, seed=3):
        n = config.n_joints
        rng = np.random.default_rng(seed + n)
        self.J = config.J * rng.uniform(1.1, 1.4, n)
        self.B = config.B + rng.uniform(0.0, 0.2, n)
        self.G = rng.uniform(1.0, 4.0, n)
        self.C = 0.05 * rng.standard_normal((n, n))
        self.q = rng.uniform(-0.2, 0.2, n)
        self.qd = np.zeros(n)
        self.dt = config.dt

    def step(self, tau):
        qdd = (tau - self.B * self.qd - self.G * np.sin(self.q) - self.C @ self.qd) / self.J
        self.qd = self.qd + self.dt * qdd
        self.q = self.q + self.dt * self.qd


def _run(ctl, config, steps, t0=0.0, k0=0, plant=None, hist=None):
    """Closed loop of ``ctl`` around a fresh (or the given) plant; ``{field: (steps, n)}``."""
    plant = plant or _Plant(config)
    hist = hist if hist is not None else {f: [] for f in FIELDS}
    n = config.n_joints
    for k in range(k0, k0 + steps):
        t = t0 + k * config.dt
        out = ctl.step(k, t, plant.q, plant.qd, *_reference(t, n))
        for f in FIELDS:
            hist[f].append(getattr(out, f))
        plant.step(out.tau)
    return {f: np.array(h) for f, h in hist.items()}


def _pair(**kw):
    a = AdaptiveController(ControllerConfig(**kw, kernel="modular"))
    b = AdaptiveController(ControllerConfig(**kw, kernel="native"))
    assert (a.kernel_name, b.kernel_name) == ("modular", "native")
    return a, b


CASES = {
    # name: (ControllerConfig kwargs, what the case must exercise)
    "1dof-es": (dict(J=[0.5], B=[0.1], cost="es"), "es"),
    "7dof-es-per-joint": (dict(J=J7, B=0.05, cost="es"), "es"),
    "7dof-ie-per-joint": (dict(J=J7, B=0.05, cost="ie"), "es"),
    "7dof-ise-per-joint-deg": (dict(J=J7, B=0.05, cost="ise", cost_unit="deg", gamma=5.0), "es"),
    "7dof-tise-per-joint": (dict(J=J7, B=0.05, cost="tise"), "es"),
    "7dof-tise-saturating": (dict(J=J7, B=0.05, cost="tise", tau_max=SAT7), "sat"),
    "7dof-es-saturating-deg": (dict(J=J7, B=0.05, cost="es", cost_unit="deg", gamma=2.0, tau_max=SAT7), "sat"),
    "7dof-ie-shared-sum": (dict(J=J7, B=0.05, cost="ie", es_mode="shared"), "es"),
    "7dof-tise-shared-sum-hz": (dict(J=J7, B=0.05, cost="tise", es_mode="shared", omega=20.0,
                                     omega_unit="hz"), "es"),
    "7dof-ise-shared-joint2": (dict(J=J7, B=0.05, cost="ise", es_mode="shared", shared_cost=1,
                                    cost_unit="deg", gamma=5.0), "es"),
    "7dof-tise-es-off": (dict(J=J7, B=0.05, cost="tise", es_enabled=False), "off"),
    "9dof-ise-per-joint": (dict(J=J7 + [0.04, 0.03], B=0.05, cost="ise"), "es"),
    # the start-up gain schedule (item 11): gain floor and bumpless xhat3 transfer
    "7dof-tise-startup": (dict(J=J7, B=0.05, cost="tise", lambda_start=60.0, t_start=0.8), "start"),
    "7dof-ie-shared-startup": (dict(J=J7, B=0.05, cost="ie", es_mode="shared", lambda_start=40.0,
                                    t_start=1.2), "start"),
    "7dof-startup-es-off": (dict(J=J7, B=0.05, cost="tise", es_enabled=False, lambda_start=50.0,
                                 t_start=0.5), "start-off"),
    # the dither fade: full amplitude to 1 s, none from 2.5 s (the run is 3 s)
    "7dof-tise-fade": (dict(J=J7, B=0.05, cost="tise", fade_start=1.0, fade_end=2.5), "fade"),
    "7dof-ie-shared-startup-fade": (dict(J=J7, B=0.05, cost="ie", es_mode="shared", lambda_start=40.0,
                                         fade_start=0.5, fade_end=2.0), "fade"),
    # ES over cycles: 0.2 s cycles after 0.1 s (7 pairs in the 3 s run); with a target every
    # cycle meets and no re-arm, it freezes after cycle 0 for good
    "7dof-ie-cycle-per-joint": (dict(J=J7, B=0.05, cost="ie", cost_unit="deg", es_update="cycle",
                                     cycle_samples=100, cycle_offset=50, alpha=2.0, gamma=30.0, lambda_min=5.0),
                                "cycle"),
    "7dof-ie-cycle-shared-joint2-startup": (dict(J=J7, B=0.05, cost="ie", es_mode="shared", shared_cost=1,
                                                 weights=(0.0, 1.0, 0.0), es_update="cycle", cycle_samples=100,
                                                 cycle_offset=50, alpha=2.0, gamma=30.0, lambda_min=5.0,
                                                 lambda_start=40.0, t_start=0.1), "cycle"),
    "7dof-tise-cycle-frozen": (dict(J=J7, B=0.05, cost="tise", es_update="cycle", cycle_samples=100,
                                    cycle_offset=0, alpha=1.0, gamma=20.0, lambda_min=5.0, cycle_target=1e9,
                                    cycle_rearm=0.0), "cycle-frozen"),
    # settle (or target) freezes, the re-arm rule un-freezes at the first costlier cycle: both, repeatedly
    "7dof-ie-cycle-settle-rearm": (dict(J=J7, B=0.05, cost="ie", cost_unit="deg", es_update="cycle", cycle_samples=100,
                                        cycle_offset=50, alpha=2.0, gamma=30.0, lambda_min=5.0, cycle_settle=0.9,
                                        cycle_rearm=1e-3), "cycle-rearm"),
    "7dof-ie-cycle-shared-target-rearm": (dict(J=J7, B=0.05, cost="ie", es_mode="shared", es_update="cycle",
                                               cycle_samples=100, cycle_offset=50, alpha=2.0, gamma=30.0,
                                               lambda_min=5.0, cycle_target=0.3, cycle_rearm=1e-3), "cycle-rearm"),
}


def _check_rearm(r, cfg):
    """Some channel froze (a whole cycle with lambda_d = lambda_hat: no dither) and later dithered again."""
    lam, lh = r["lambda_d"], r["lambda_hat"]
    M, k0 = cfg.cycle_samples, cfg.cycle_offset
    cycles = (lam.shape[0] - k0) // M
    seen = False
    for ch in range(lam.shape[1]):
        dith = [bool(np.any(lam[k0 + c * M:k0 + (c + 1) * M, ch] != lh[k0 + c * M:k0 + (c + 1) * M, ch]))
                for c in range(cycles)]
        seen |= any(not a and b for i, a in enumerate(dith) for b in dith[i + 1:])
    assert seen, "no freeze followed by a re-arm"


def _check_startup(r, cfg):
    """The schedule did what it says: lambda_start at t = 0, above the ES gain early on,
    the ES gain alone (lambda_d_ini with ES off) from t_start on."""
    lam = r["lambda_d"]
    t = np.arange(lam.shape[0]) * cfg.dt
    assert np.all(lam[0] == cfg.lambda_start)
    assert np.all(lam[t < 0.25 * cfg.t_start] > cfg.lambda_d_ini + 2 * cfg.alpha)
    late = t >= cfg.t_start + cfg.dt
    if not cfg.es_enabled:
        assert np.all(lam[late] == cfg.lambda_d_ini)
    else:
        assert np.all(np.abs(lam[late] - r["lambda_hat"][late]) <= cfg.alpha * (1 + 1e-12))  # (26) alone


def _check_cycles(r, cfg, frozen=False):
    """ES over cycles did what it says: lambda_hat moves only at the end of odd cycles; lambda_d is
    lambda_hat -+ alpha by cycle (lambda_hat before cycle 0), or lambda_hat - alpha for good once frozen."""
    lam, lh = r["lambda_d"], r["lambda_hat"]
    k = np.arange(lam.shape[0])
    i = k - cfg.cycle_offset
    moved = np.flatnonzero((lh[1:] != lh[:-1]).any(axis=1)) + 1          # lambda_hat(k) differs from k-1
    M = cfg.cycle_samples
    if frozen:
        assert np.all(lam[i >= 0] == cfg.lambda_d_ini - cfg.alpha) and moved.tolist() == [cfg.cycle_offset + M]
        return
    assert moved.size >= 3 and np.all((moved - cfg.cycle_offset) % (2 * M) == 0)
    late = (i >= 0) & (k * cfg.dt >= cfg.t_start + cfg.dt)
    sign = np.where((i // M) % 2 == 0, -1.0, 1.0)[:, None]
    assert_array_equal(lam[late], lh[late] + sign[late] * cfg.alpha)


@pytest.mark.parametrize("case", list(CASES))
def test_native_is_bit_identical_to_modular(case):
    kwargs, exercises = CASES[case]
    cfg = ControllerConfig(**kwargs)
    a, b = _pair(**kwargs)
    ra, rb = _run(a, cfg, 1500), _run(b, cfg, 1500)
    for f in FIELDS:
        assert_array_equal(rb[f], ra[f], err_msg=f"{case}: {f}")
    # the case exercises what its name says (else it could not fail for that reason)
    if exercises == "off":
        assert np.all(ra["lambda_d"] == cfg.lambda_d_ini)
    elif exercises.startswith("start"):
        _check_startup(ra, cfg)
    elif exercises == "cycle-rearm":
        _check_rearm(ra, cfg)
    elif exercises.startswith("cycle"):
        _check_cycles(ra, cfg, frozen=exercises == "cycle-frozen")
    elif exercises == "fade":
        t = np.arange(ra["lambda_d"].shape[0]) * cfg.dt
        assert np.ptp(ra["lambda_hat"][t < cfg.fade_start], axis=0).min() > 1e-3, "ES did not adapt"
        frozen = t >= cfg.fade_end + cfg.dt
        assert np.all(ra["lambda_d"][frozen] == ra["lambda_hat"][frozen])   # no dither
        assert np.all(ra["lambda_hat"][frozen] == ra["lambda_hat"][frozen][0])  # ES stopped
    else:
        assert np.ptp(ra["lambda_hat"], axis=0).min() > 1e-3, "ES did not adapt lambda_hat"
    if exercises == "sat":
        assert ra["saturated"].any() and not ra["saturated"].all()
    if cfg.es_mode == "shared":
        assert np.all(ra["lambda_d"] == ra["lambda_d"][:, :1])
    assert np.all(np.isfinite(ra["tau"]))


def test_tise_clock_is_the_callers_t():
    """TISE (47) weighs by the ``t`` passed to step (here a run that started 0.5 s earlier)."""
    kw = dict(J=J7, B=0.05, cost="tise")
    cfg = ControllerConfig(**kw)
    a, b = _pair(**kw)
    ra, rb = _run(a, cfg, 600, t0=0.5), _run(b, cfg, 600, t0=0.5)
    for f in FIELDS:
        assert_array_equal(rb[f], ra[f], err_msg=f)
    c = AdaptiveController(ControllerConfig(**kw, kernel="native"))
    assert not np.array_equal(_run(c, cfg, 600)["cost"], rb["cost"])   # t matters


@pytest.mark.parametrize("joints,window", [(7, 2), (7, 5), (1, 12)])
@pytest.mark.parametrize("cost", ["ie", "ise", "tise"])
def test_window_longer_than_one_sample_is_bit_identical(cost, joints, window):
    """The windowed trapezoid mean is summed in the C core's order: the same bits from step 0
    (one joint and 12 samples: where a numpy sum over the window would go pairwise)."""
    kw = dict(J=J7[:joints], B=0.05, cost=cost, window_samples=window)
    cfg = ControllerConfig(**kw)
    a, b = _pair(**kw)
    ra, rb = _run(a, cfg, 1500), _run(b, cfg, 1500)
    for f in FIELDS:
        assert_array_equal(rb[f], ra[f], err_msg=f)
    assert np.ptp(ra["lambda_hat"], axis=0).min() > 1e-3


CYCLE_KW = dict(cost="ie", cost_unit="deg", es_update="cycle", cycle_samples=100, cycle_offset=50, alpha=2.0,
                gamma=30.0, lambda_min=5.0)


@pytest.mark.parametrize("kw", [dict(cost="tise"), dict(cost="ise", es_mode="shared"),
                                dict(cost="tise", window_samples=3), CYCLE_KW],
                         ids=["tise", "ise-shared", "tise-window3", "ie-cycle"])
def test_state_restore_repeats_bit_for_bit(kw):
    """get_state after 300 steps -> set_state into a fresh native controller -> the next 300 steps
    are the bits the uninterrupted controller produces (plant state restored alike)."""
    kw = dict(J=J7, B=0.05, **kw)
    cfg = ControllerConfig(**kw)
    ctl = AdaptiveController(ControllerConfig(**kw, kernel="native"))
    plant = _Plant(cfg)
    _run(ctl, cfg, 300, plant=plant)
    state = ctl.get_state()
    q, qd = plant.q.copy(), plant.qd.copy()
    cont = _run(ctl, cfg, 300, k0=300, plant=plant)
    other = AdaptiveController(ControllerConfig(**kw, kernel="native"))
    other.step(0, 0.0, np.ones(7), np.zeros(7), *_reference(0.0, 7))     # some other state first
    other.set_state(state)
    plant2 = _Plant(cfg)
    plant2.q, plant2.qd = q, qd
    again = _run(other, cfg, 300, k0=300, plant=plant2)
    for f in FIELDS:
        assert_array_equal(again[f], cont[f], err_msg=f)
    assert other.get_state() == ctl.get_state()


@pytest.mark.parametrize("law", ["sample", "cycle"])
@pytest.mark.parametrize("direction", ["modular->native", "native->modular"])
def test_state_moves_between_kernels(direction, law):
    """A state taken from one kernel continues in the other with the same bits (TISE, N = 1:
    the cost history is in the state; ES over cycles mid-cycle: the cycle sums are too) and the
    two kernels report equal states."""
    kw = dict(J=J7, B=0.05, cost="tise", tau_max=SAT7)
    if law == "cycle":
        kw.update(es_update="cycle", cycle_samples=150, cycle_offset=20, alpha=1.0, gamma=20.0, lambda_min=5.0)
    cfg = ControllerConfig(**kw)
    src_kernel, dst_kernel = direction.split("->")
    ref = AdaptiveController(ControllerConfig(**kw, kernel="modular"))
    nat = AdaptiveController(ControllerConfig(**kw, kernel="native"))
    plant, plant_n = _Plant(cfg), _Plant(cfg)
    _run(ref, cfg, 400, plant=plant)
    _run(nat, cfg, 400, plant=plant_n)
    s_mod, s_nat = ref.get_state(), nat.get_state()
    assert_array_equal(s_nat.smcspo.xhat, s_mod.smcspo.xhat)
    assert s_nat.es == s_mod.es and s_nat.cost_pos == s_mod.cost_pos
    keep = np.arange(2) != s_mod.cost_pos          # the slot at cost_pos is unused (overwritten next)
    assert_array_equal(s_nat.cost_ring[keep], s_mod.cost_ring[keep])
    q, qd = plant.q.copy(), plant.qd.copy()
    cont = _run(ref, cfg, 400, k0=400, plant=plant)
    dst = AdaptiveController(ControllerConfig(**kw, kernel=dst_kernel))
    dst.set_state(s_mod if src_kernel == "modular" else s_nat)
    p2 = _Plant(cfg)
    p2.q, p2.qd = q, qd
    again = _run(dst, cfg, 400, k0=400, plant=p2)
    for f in FIELDS:
        assert_array_equal(again[f], cont[f], err_msg=f)


def test_reset_repeats_the_run():
    cfg = ControllerConfig(J=J7, B=0.05, cost="ise", kernel="native")
    ctl = AdaptiveController(cfg)
    first = _run(ctl, cfg, 200)
    ctl.reset()
    second = _run(ctl, cfg, 200)
    for f in FIELDS:
        assert_array_equal(second[f], first[f], err_msg=f)


def test_outputs_are_fresh_arrays():
    ctl = AdaptiveController(ControllerConfig(J=[1.0, 1.0], kernel="native"))
    x = [np.full(2, 0.05), np.zeros(2), np.full(2, 0.1), np.zeros(2), np.zeros(2)]
    o1 = ctl.step(0, 0.0, *x)
    keep = {f: getattr(o1, f).copy() for f in FIELDS}
    ctl.step(1, 0.002, *x)
    for f in FIELDS:
        assert_array_equal(getattr(o1, f), keep[f], err_msg=f)
    assert o1.saturated.dtype == bool


def test_phase_compensated_seeker_subclass_runs_its_own_law():
    """A seeker subclass overriding adapt_rows (orchestrator.experiments.paper_es) is honoured: (25)-(26)
    then run in Python on the C state, bit-identical to the modular kernel with that seeker."""
    from smcspo.orchestrator.experiments.paper_es import PhaseCompensatedController

    kw = dict(J=J7, B=0.05, cost="ise", gamma=50.0)
    cfg = ControllerConfig(**kw)
    a = PhaseCompensatedController(ControllerConfig(**kw, kernel="modular"))
    b = PhaseCompensatedController(ControllerConfig(**kw, kernel="native"))
    assert b.kernel_name == "native" and not b.kernel.es_in_c
    ra, rb = _run(a, cfg, 800), _run(b, cfg, 800)
    for f in FIELDS:
        assert_array_equal(rb[f], ra[f], err_msg=f)
    plain = _run(AdaptiveController(ControllerConfig(**kw, kernel="native")), cfg, 800)
    assert not np.array_equal(plain["lambda_hat"], rb["lambda_hat"])   # the subclass's law differs


@pytest.mark.parametrize("first", [True, False], ids=["first-step", "later-step"])
@pytest.mark.parametrize("which", ["q", "qd", "q_ref", "qd_ref", "qdd_ref", "t"])
def test_nonfinite_input_raises_and_commits_nothing(which, first):
    kw = dict(J=[1.0, 0.5, 0.3], cost="tise", weights=(0.0, 0.0, 0.0))
    ctl = AdaptiveController(ControllerConfig(**kw, kernel="native"))
    twin = AdaptiveController(ControllerConfig(**kw, kernel="native"))
    x = {"q": np.full(3, 0.05), "qd": np.zeros(3), "q_ref": np.full(3, 0.1), "qd_ref": np.zeros(3),
         "qdd_ref": np.zeros(3)}
    k = 0
    if not first:
        for c in (ctl, twin):
            c.step(0, 0.0, *x.values())
        k = 1
    bad = {key: v.copy() for key, v in x.items()}
    t = k * 0.002
    if which == "t":
        t = float("nan")
        match = "t must be finite"
    else:
        bad[which][1] = np.inf
        match = rf"{which} contains NaN or inf at joint\(s\) \[1\]"
    with pytest.raises(ParameterError, match=match):
        ctl.step(k, t, *bad.values())
    assert ctl.get_state() == twin.get_state()
    assert_array_equal(ctl.step(k, k * 0.002, *x.values()).tau, twin.step(k, k * 0.002, *x.values()).tau)


def test_bad_shapes_and_types_name_the_input():
    ctl = AdaptiveController(ControllerConfig(J=[1.0, 0.5], kernel="native"))
    z = np.zeros(2)
    with pytest.raises(ParameterError, match=r"qd must have shape \(2,\)"):
        ctl.step(0, 0.0, z, np.zeros(3), z, z, z)
    with pytest.raises(ParameterError, match=r"q_ref must have shape \(2,\)"):
        ctl.step(0, 0.0, z, z, np.zeros((2, 1)), z, z)
    with pytest.raises(ParameterError, match="k must be an integer"):
        ctl.step(0.5, 0.0, z, z, z, z, z)
    with pytest.raises(ParameterError, match="t must be a number"):
        ctl.step(0, "now", z, z, z, z, z)
    assert not ctl.initialised
    # numpy scalars and lists are accepted (converted)
    out = ctl.step(np.int64(0), np.float64(0.0), [0.1, 0.2], z, z, z, z)
    assert_array_equal(out.xhat1, [0.1, 0.2])


def test_diverging_state_raises_smcspo_error():
    ctl = AdaptiveController(ControllerConfig(J=[1.0], kernel="native"))
    z = np.zeros(1)
    ctl.step(0, 0.0, z, z, z, z, z)
    st = ctl.get_state()
    st.smcspo.xhat[1] = 1e308
    ctl.set_state(st)
    with pytest.raises(SmcspoError, match="diverged"):
        ctl.step(1, 0.002, z, z, z, z, z)


def test_default_kernel_is_native_when_it_builds():
    assert ControllerConfig(J=[1.0]).kernel == "auto"
    assert AdaptiveController(ControllerConfig(J=[1.0])).kernel_name == "native"
    with pytest.raises(ParameterError, match="kernel must be one of"):
        ControllerConfig(J=[1.0], kernel="numba")


def test_without_a_compiler(monkeypatch, tmp_path):
    """No gcc and nothing cached: "native" raises naming the fix; "auto" warns and runs modular."""
    monkeypatch.setenv("SMCSPO_BUILD_DIR", str(tmp_path))
    monkeypatch.setattr(native, "compiler", lambda: None)
    native.load_library.cache_clear()
    try:
        with pytest.raises(SmcspoError, match=r"install gcc: apt-get install gcc"):
            AdaptiveController(ControllerConfig(J=[1.0, 2.0], kernel="native"))
        with pytest.warns(RuntimeWarning, match=r"using kernel='modular'.*install gcc"):
            ctl = AdaptiveController(ControllerConfig(J=[1.0, 2.0]))
        assert ctl.kernel_name == "modular"
        ctl.step(0, 0.0, np.zeros(2), np.zeros(2), np.ones(2), np.zeros(2), np.zeros(2))
    finally:
        native.load_library.cache_clear()


def test_build_is_cached_and_keyed_by_the_sources(monkeypatch, tmp_path):
    monkeypatch.setenv("SMCSPO_BUILD_DIR", str(tmp_path))
    lib = native.build_library(2)
    assert lib.parent == tmp_path / "native" and lib.is_file()
    mtime = lib.stat().st_mtime_ns
    assert native.build_library(2) == lib and lib.stat().st_mtime_ns == mtime      # cache hit
    assert native.library_path(3) != lib                                            # n is in the key
    monkeypatch.setattr(native, "CFLAGS", native.CFLAGS + ("-g",))
    assert native.library_path(2) != lib                                            # so are the flags


def test_concurrent_builds_share_one_library(tmp_path):
    """Two processes building into an empty build root at once both get the same, loadable library."""
    code = ("import sys; from controller import native; p = native.build_library(4); "
            "native.load_library(4); print(p)")
    env = {**os.environ, "SMCSPO_BUILD_DIR": str(tmp_path)}
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=60) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    paths = {o[0].strip() for o in outs}
    assert len(paths) == 1
    assert not list((tmp_path / "native").glob("*.tmp.so"))


def test_fmu_and_native_kernel_give_the_same_bits():
    """One implementation: the controller FMU (fmpy) and kernel="native" on the same samples."""
    from smcspo.common.errors import FmuError
    from smcspo.fmu.controller_fmu import FmuController, build_controller_fmu

    try:
        fmu = build_controller_fmu()
    except FmuError as exc:
        pytest.skip(f"controller FMU cannot be built here: {exc}")
    kw = dict(J=J7, B=0.05, cost="tise", tau_max=SAT7, es_mode="shared")
    cfg = ControllerConfig(**kw, kernel="native")
    ctl = AdaptiveController(cfg)
    plant = _Plant(cfg)
    with FmuController(cfg, fmu) as fm:
        for k in range(500):
            t = k * cfg.dt
            ref = _reference(t, 7)
            a = ctl.step(k, t, plant.q, plant.qd, *ref)
            b = fm.step(k, t, plant.q, plant.qd, *ref)
            for f in FIELDS:
                assert_array_equal(getattr(b, f), getattr(a, f), err_msg=f"{f} at k = {k}")
            plant.step(a.tau)


def _run_into(ctl, config, steps):
    """As _run, through ``step_into`` (the controller participant's path): rows into one (12, n) buffer."""
    plant = _Plant(config)
    n = config.n_joints
    rows = np.full((12, n), np.nan)
    hist = {f: [] for f in FIELDS}
    for k in range(steps):
        t = k * config.dt
        ctl.step_into(k, t, plant.q, plant.qd, *_reference(t, n), rows)
        for i, f in enumerate(FIELDS):
            hist[f].append(rows[i].copy())
        plant.step(rows[0].copy())
    return {f: np.array(h) for f, h in hist.items()}


@pytest.mark.parametrize("kernel", ["native", "modular", "fused"])
@pytest.mark.parametrize("case", ["7dof-tise-saturating", "7dof-ie-shared-sum", "1dof-es"])
def test_step_into_writes_the_bits_of_step(kernel, case):
    kwargs, _ = CASES[case]
    cfg = ControllerConfig(**kwargs)
    ref = _run(AdaptiveController(ControllerConfig(**kwargs, kernel=kernel)), cfg, 600)
    got = _run_into(AdaptiveController(ControllerConfig(**kwargs, kernel=kernel)), cfg, 600)
    for f in FIELDS:
        assert_array_equal(got[f], np.asarray(ref[f], dtype=float), err_msg=f"{kernel} {case}: {f}")
    if case == "7dof-tise-saturating":
        assert got["saturated"].any() and not got["saturated"].all()


def test_step_into_phase_compensated_subclass_and_errors():
    from smcspo.orchestrator.experiments.paper_es import PhaseCompensatedController

    kw = dict(J=J7, B=0.05, cost="ise", gamma=50.0)
    cfg = ControllerConfig(**kw)
    ref = _run(PhaseCompensatedController(ControllerConfig(**kw, kernel="native")), cfg, 400)
    got = _run_into(PhaseCompensatedController(ControllerConfig(**kw, kernel="native")), cfg, 400)
    for f in FIELDS:
        assert_array_equal(got[f], np.asarray(ref[f], dtype=float), err_msg=f)
    ctl = AdaptiveController(ControllerConfig(J=J7, B=0.05))
    rows = np.zeros((12, 7))
    z = np.zeros(7)
    with pytest.raises(ParameterError, match="q_ref"):
        ctl.step_into(0, 0.0, z, z, np.zeros(6), z, z, rows)
    bad = z.copy()
    bad[3] = np.nan
    with pytest.raises(ParameterError):
        ctl.step_into(0, 0.0, bad, z, z, z, z, rows)
    assert not rows.any()  # a rejected step writes nothing
