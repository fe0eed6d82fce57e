"""Issue 9, failure reports: a non-finite load names its source and time, a broken callback is a
CallbackError naming it, and every run reports (and warns about) the quality of its own numbers.

The quality numbers are checked against the test's own computation from the recorded channels
of the NPZ (energy balance, momenta of a free chain), not against dolfmb's code.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from dolfmb import cli
from dolfmb.expressions import parse_expression
from dolfmb.integrate import CallbackError, SolverError, callback_value
from dolfmb.laws import TimeLaw
from dolfmb.scene import (
    Actuator,
    Base,
    DistributedLoad,
    FlexibleBody,
    Joint,
    RigidBody,
    Scene,
    Solver,
)
from dolfmb.simulate import QUALITY_THRESHOLD, AccuracyWarning, simulate
from tests.scenes import SMALL_BAR_TOML, hub_with_appendage, loaded_arm

DEMO = Path(__file__).parents[1] / "demos" / "two_link_arm.toml"
#: NaN at every time: c = ramp_time / 2 pi overflows when squared and multiplies cos(t / c) - 1 = 0
NAN_LAW = TimeLaw(law="spinup", rate=1.0, ramp_time=1e308)
#: finite on the 65-point grid of the load-time check over [0, 0.01] s (cos = 1 there), NaN between
NAN_BETWEEN_SAMPLES = "sqrt(cos(2*pi*6400*t))"
TIME = re.compile(r"at (?:x = [-\d.e+]+ m, )?t = ([-\d.e+]+) s")


def bar(name: str = "a") -> FlexibleBody:
    return FlexibleBody(name=name, length=1.0, cells=2, degree=2, rho=2700.0, E=7e10, G=2.7e10,
                        A=1e-4, Iy=1e-9, Iz=1e-9)


def one_bar(torque, t_end: float = 0.05, dt: float = 1e-2, **kw) -> Scene:
    joint = Joint(kind="revolute", axes=((0, 0, 1),), torques=(torque,))
    return Scene(name="one bar", solver=Solver(t_end=t_end, dt=dt), base=Base(kind="revolute", joint=joint),
                 bodies=[bar()], **kw)


def times_in(message: str) -> list[float]:
    return [float(t) for t in TIME.findall(message)]


# ------------------------------------------------------------------ non-finite loads, by source


def test_nan_time_law_of_a_hinge_torque_is_named_with_its_time():
    """A sinusoid whose phase frequency * t overflows (t >= 1.8 s): NaN, not 'residual 0.000e+00'."""
    law = TimeLaw(law="sinusoid", amplitude=1.0, frequency=1e308)
    with pytest.raises(SolverError) as e:
        simulate(one_bar(law, t_end=2.5, dt=0.5), progress=False)
    message = str(e.value)
    assert "hinge torque joint1.torque1 (base.torques[0]) is nan" in message, message
    assert "sinusoid law" in message and "frequency = 1e+308" in message
    assert "residual 0.000e+00" not in message and "\n" not in message
    (t,) = times_in(message.partition("failed: ")[2] or message)
    with np.errstate(all="ignore"):
        assert t >= 1.79 and not math.isfinite(float(law.value_at(t)))


def test_nan_base_load_is_named():
    scene = hub_with_appendage(0.01, 0.03)
    scene.base = dataclasses.replace(scene.base, force=(0.0, NAN_LAW, 0.0))
    with pytest.raises(SolverError) as e:
        simulate(scene, progress=False)
    assert str(e.value).startswith("base load base.force_y (base.force[1]) is nan"), str(e.value)
    assert times_in(str(e.value)) == [0.0]


def actuated_bar(signal) -> Scene:
    """One bar with an actuator (a uniform lateral force per unit u) and a distributed load that is NaN
    between the sample points of the scene check: same forms for any signal."""
    return one_bar(0.0, t_end=0.01, dt=1e-3,
                   actuators=[Actuator(name="push", body="a", force=(0.0, 1.0, 0.0), signal=signal)],
                   loads=[DistributedLoad(body="a", force=(0.0, parse_expression(NAN_BETWEEN_SAMPLES), 0.0))])


def test_nan_actuator_signal_is_named():
    with pytest.raises(SolverError) as e:
        simulate(actuated_bar(NAN_LAW), progress=False)
    assert str(e.value).startswith("actuator 'push' (actuators[0].signal) is nan"), str(e.value)
    assert "spinup law (rate = 1, ramp_time = 1e+308)" in str(e.value)


def test_nan_distributed_load_is_named_by_the_command_line(tmp_path, capsys):
    """The scene check passes (the expression is finite on its grid); the step that meets the NaN names
    the load, the expression, the body, x and t: exit 3, one line, results so far kept."""
    toml = tmp_path / "nan_load.toml"
    toml.write_text(f'''name = "nan load"
[solver]
t_end = 0.01
dt = 1e-3
[base]
kind = "revolute"
torques = [0.0]
{SMALL_BAR_TOML}[[loads]]
body = "a"
force = [0, "{NAN_BETWEEN_SAMPLES}", 0]
[[actuators]]
name = "push"
body = "a"
force = [0, 1, 0]
signal = 0.5
''')
    out = tmp_path / "r.npz"
    assert cli.main(["run", str(toml), "-o", str(out), "--no-progress"]) == 3
    lines = capsys.readouterr().err.strip().splitlines()
    (line,) = [ln for ln in lines if ln.startswith("dolfmb: error:")]
    assert re.match(r"dolfmb: error: step at t = [\d.e-]+ s failed: the residual is not finite \(NaN/Inf\): "
                    rf"distributed load loads\[0\]\.force\[1\] = '{re.escape(NAN_BETWEEN_SAMPLES)}' on body 'a' "
                    r"is nan at x = [\d.e-]+ m, t = [\d.e-]+ s", line), line
    (t,) = times_in(line.partition("failed: ")[2])
    assert np.cos(2 * np.pi * 6400 * t) < 0  # the expression really is NaN there
    assert np.load(out)["t"].tolist() == [0.0]  # the record at t = 0 is kept
    assert "residual 0.000e+00" not in line


# ------------------------------------------------------------------ callbacks


def test_raising_callback_is_a_callback_error_naming_joint_dof_and_time(tmp_path):
    """A torque callback of the elbow (hinge 2) that raises once t > 0.021 s: midpoint evaluates it at
    the step's midpoint t = 0.025 s; the original exception is the cause; the NPZ is kept."""

    def elbow(t, state):
        if t > 0.021:
            raise ValueError("encoder lost")
        return 0.1

    scene = loaded_arm(0.01, 0.05)
    scene.hinges = [dataclasses.replace(scene.hinges[0], torques=(elbow,))]
    out = tmp_path / "r.npz"
    with pytest.raises(CallbackError) as e:
        simulate(scene, out, progress=False)
    assert isinstance(e.value, SolverError)
    assert str(e.value) == ("step at t = 0.02 s failed: callback test_raising_callback_is_a_callback_error_naming_"
                            "joint_dof_and_time.<locals>.elbow for hinge torque joint2.torque1 "
                            "(hinges[0].torques[0]) raised ValueError at t = 0.025 s: encoder lost")
    assert isinstance(e.value.__cause__, ValueError) and str(e.value.__cause__) == "encoder lost"
    assert e.value.source == "hinge torque joint2.torque1 (hinges[0].torques[0])"
    assert e.value.time == pytest.approx(0.025) and e.value.callback is elbow
    assert np.allclose(np.load(out)["t"], [0.0, 0.01, 0.02])


def test_callback_failing_at_t0_still_writes_the_results_and_their_cost(tmp_path):
    """The loads at t = 0 are evaluated inside the run's try/finally: a callback that raises there
    leaves an NPZ marked incomplete, with the cost of the run (no step) and the build time."""

    def broken(t, state):
        raise RuntimeError("not connected")

    scene = loaded_arm(0.01, 0.05)
    scene.hinges = [dataclasses.replace(scene.hinges[0], torques=(broken,))]
    out = tmp_path / "r.npz"
    with pytest.raises(CallbackError, match="raised RuntimeError at t = 0 s: not connected"):
        simulate(scene, out, progress=False)
    npz = np.load(out)
    assert not bool(npz["complete"])
    assert int(npz["cost_steps"]) == 0 and float(npz["cost_build_s"]) > 0 and float(npz["cost_steps_s"]) == 0


def test_string_returning_callback_is_rejected():
    with pytest.raises(CallbackError) as e:
        simulate(one_bar(lambda t, state: "0.1"), progress=False)
    assert str(e.value) == ("callback test_string_returning_callback_is_rejected.<locals>.<lambda> for hinge "
                            "torque joint1.torque1 (base.torques[0]) returned '0.1' (str) at t = 0 s: it must "
                            "return a finite real number (N m)")


@pytest.mark.parametrize("value, shown", [
    ("0.1", "'0.1' (str)"), (True, "True (bool)"), (None, "None (NoneType)"), (1 + 2j, "(1+2j) (complex)"),
    (np.array([0.1]), "[0.1] (ndarray of shape (1,))"), (np.bool_(False), "False (bool)"),
    (float("nan"), "nan"), (-math.inf, "-inf"), (np.float64(np.inf), "inf"),
])
def test_callback_values_that_are_not_finite_real_numbers(value, shown):
    with pytest.raises(CallbackError) as e:
        callback_value(lambda t, s: value, 0.5, dict, "actuator 'u' (actuators[0].signal)")
    assert f"for actuator 'u' (actuators[0].signal) returned {shown} at t = 0.5 s: it must return a finite real " \
           "number" in str(e.value), str(e.value)


@pytest.mark.parametrize("value", [0.1, 2, np.float32(0.5), np.int64(3), np.array(0.25)])
def test_callback_values_that_are_accepted(value):
    assert callback_value(lambda t, s: value, 0.0, dict, "x") == float(value)


def test_bodysystem_update_loads_checks_the_same():
    from dolfmb.bodysystem import BodySystem

    system = BodySystem(one_bar(lambda t, state: "0.1"))
    with pytest.raises(CallbackError, match=r"for hinge torque joint1.torque1 \(base.torques\[0\]\) returned '0.1'"):
        system.update_loads(0.0, dict)
    system = BodySystem(one_bar(NAN_LAW))
    with pytest.raises(SolverError, match=r"^hinge torque joint1.torque1 \(base.torques\[0\]\) is nan"):
        system.update_loads(0.0)


# ------------------------------------------------------------------ the quality report


def energy_residual(r) -> float:
    """The test's own: max |E - E(0)| over the largest of max |T|, |V|, |P|, |W|."""
    E = r["kinetic"] + r["strain"] + r["potential"] - r["work"] + r["dissipated"]
    scale = max(np.abs(r[k]).max() for k in ("kinetic", "strain", "potential", "work"))
    return float(np.abs(E - E[0]).max() / scale)


def short_arm_toml(tmp_path: Path, dt: float) -> Path:
    """The two-link demo over 0.5 s, every step recorded."""
    text = DEMO.read_text()
    for old, new in (("t_end = 2.5 ", "t_end = 0.5 "), ("dt = 2.0e-3 ", f"dt = {dt!r} "),
                     ("output_every = 5 ", "output_every = 1 ")):
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / f"arm_{dt:g}.toml"
    path.write_text(text)
    return path


QUALITY_LINE = re.compile(r"dolfmb: quality: energy balance ([\d.e+-]+) of the energy scale, "
                          r"(\d+\.\d) Newton its/step")


def test_coarse_step_is_reported_and_warned_by_the_command_line(tmp_path, capsys):
    """dt = 0.25 s on the two-link arm (0.5 s): the balance is off by ~12 %: exit 0, the quality line
    on stdout, one warning line on stderr; the numbers agree with the test's own from the NPZ."""
    out = tmp_path / "coarse.npz"
    assert cli.main(["run", str(short_arm_toml(tmp_path, 0.25)), "-o", str(out), "--no-progress"]) == 0
    captured = capsys.readouterr()
    r = np.load(out)
    mine = energy_residual(r)
    assert mine > 0.05
    assert float(r["quality_energy_residual"]) == pytest.approx(mine, rel=1e-12)
    assert math.isnan(float(r["quality_momentum_residual"]))  # revolute base: not applicable
    (line,) = [ln for ln in captured.out.splitlines() if ln.startswith("dolfmb: quality:")]
    match = QUALITY_LINE.fullmatch(line)
    assert match, line
    assert float(match[1]) == pytest.approx(mine, rel=0.05)  # two significant digits
    assert float(match[2]) == pytest.approx(float(r["cost_newton_iterations"]) / float(r["cost_steps"]), abs=0.05)
    warned = [ln for ln in captured.err.splitlines() if ln.startswith("dolfmb: warning:")]
    assert len(warned) == 1 and "the energy balance is off by" in warned[0] and "solver.dt = 0.25 s" in warned[0]


def test_fine_step_has_a_small_residual_and_no_warning(tmp_path):
    from dolfmb.scene import load_scene

    out = tmp_path / "fine.npz"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        simulate(load_scene(short_arm_toml(tmp_path, 0.01)), out, progress=False)
    assert not [w for w in caught if issubclass(w.category, AccuracyWarning)], [str(w.message) for w in caught]
    r = np.load(out)
    mine = energy_residual(r)
    assert float(r["quality_energy_residual"]) == pytest.approx(mine, rel=1e-12)
    assert mine < 1e-3 < QUALITY_THRESHOLD  # measured 2.2e-4


def test_momentum_residual_of_a_free_chain(tmp_path):
    """Hub with a boom, free, no loads (midpoint): momenta conserved to the Newton tolerance; the
    residual recomputed here from P, H, the kinetic energy, the centreline and the scene's masses."""
    scene = hub_with_appendage(0.02, 0.2)
    out = tmp_path / "hub.npz"
    simulate(scene, out, progress=False)
    r = np.load(out)
    mass = sum(b.mass if isinstance(b, RigidBody) else b.rho * b.A * b.length for b in scene.bodies)
    p_kin = math.sqrt(2 * mass * r["kinetic"].max())
    r_max = np.linalg.norm(r["centreline"], axis=-1).max()
    P, H = r["linear_momentum"], r["angular_momentum"]
    s_P = max(np.linalg.norm(P, axis=1).max(), p_kin)
    s_H = max(np.linalg.norm(H, axis=1).max(), r_max * p_kin)
    mine = max(np.linalg.norm(P - P[0], axis=1).max() / s_P, np.linalg.norm(H - H[0], axis=1).max() / s_H)
    assert float(r["quality_momentum_residual"]) == pytest.approx(mine, rel=1e-9, abs=1e-15)
    assert mine < 1e-8
    assert float(r["quality_energy_residual"]) == pytest.approx(energy_residual(r), rel=1e-12)


def test_quality_of_degenerate_channels():
    """Nothing moves: NaN (n/a), no warning; a non-finite work: inf and a warning (no System needed)."""
    from dolfmb.simulate import quality_summary, quality_warnings, run_quality

    scene = one_bar(0.0)
    zeros = {"t": [0.0, 0.1], "linear_momentum": np.zeros((2, 3)), "angular_momentum": np.zeros((2, 3)),
             "centreline": np.zeros((2, 5, 3)), **{k: [0.0, 0.0] for k in ("kinetic", "strain", "potential", "work",
                                                                            "dissipated")}}
    rest = run_quality(scene, zeros)
    assert all(math.isnan(float(v)) for v in rest.values()) and quality_warnings(scene, rest) == []
    assert quality_summary({**rest, "cost_steps": np.array(10), "cost_newton_iterations": np.array(23)}) == \
        "energy balance n/a, 2.3 Newton its/step"
    broken = run_quality(scene, {**zeros, "kinetic": [0.0, 1.0], "work": [0.0, math.nan]})
    assert float(broken["quality_energy_residual"]) == math.inf
    (message,) = quality_warnings(scene, broken)
    assert "not finite" in message


def test_no_energy_balance_for_a_prescribed_base():
    """A driven base does work that no channel records: the energy residual is not applicable (NaN),
    and no AccuracyWarning fires on a fine run whose recorded energies alone do not balance."""
    from dolfmb.scene import Base, Scene, Solver
    from tests.scenes import aluminium_bar

    base = Base(kind="prescribed", attitude_law=TimeLaw(law="spinup", rate=3.0, ramp_time=0.1))
    scene = Scene(name="spin", solver=Solver(t_end=0.05, dt=1e-3), base=base, bodies=[aluminium_bar("beam", 1.0)])
    with warnings.catch_warnings():
        warnings.simplefilter("error", AccuracyWarning)
        result = simulate(scene, progress=False)
    E = result["kinetic"] + result["strain"] - result["work"]
    assert np.max(np.abs(E - E[0])) > 1e-2 * np.max(result["kinetic"])  # the recorded energies do not balance
    assert np.isnan(result["quality_energy_residual"])
