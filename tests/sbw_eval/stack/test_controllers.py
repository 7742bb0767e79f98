"""Feel controllers as plug-ins: resolution, the plug-in kernels, scenarios and the envs."""

import numpy as np
import pandas as pd
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack import controllers
from sbw_eval.stack.controllers import MAX_STATE, N_SIG, SIG_SAMPLE_TIME, FeelController
from sbw_eval.stack.controllers.builtin import BUILT_INS, MODE, builtin_step, proposed_step
from sbw_eval.stack.simulate import SbwConfig, SbwInputs, run_reference, simulate, simulate_batch

ARM = {"arm_stiffness_nm_per_rad": 30.0, "arm_damping_nms_per_rad": 0.3}
CLONE = "tests.sbw_eval.stack.plugin_fixture:RACK_FORCE_CLONE"
PYTHON_PE = "tests.sbw_eval.stack.plugin_fixture:POSITION_ERROR_PYTHON"
EXAMPLE = "examples.custom_controller.spring_damper:SPRING_DAMPER"
EXAMPLE_PY = "examples.custom_controller.spring_damper:SPRING_DAMPER_PYTHON"


def weave(duration_s: float = 0.4) -> SbwInputs:
    t = np.arange(round(duration_s * 1000)) * 1e-3
    return SbwInputs(
        duration_s=duration_s,
        target_angle_rad=0.5 * np.sin(2 * np.pi * 0.8 * t),
        speed_mps=np.linspace(15.0, 18.0, t.size),
        rack_disturbance_nm=np.where((t > 0.2) & (t < 0.25), 30.0, 0.0),
    )


def floats(df: pd.DataFrame) -> pd.DataFrame:
    return df[[c for c in df.columns if df[c].dtype.kind == "f"]]


@pytest.mark.parametrize(
    "name, message",
    [
        ("nonsense", "import path"),
        ("no_such_package.mod:X", "no module named 'no_such_package'"),
        ("tests.sbw_eval.stack.plugin_fixture:MISSING", "no attribute"),
        ("tests.sbw_eval.stack.plugin_fixture:NOT_A_CONTROLLER", "not a FeelController"),
    ],
)
def test_unknown_controllers_are_rejected_with_the_reason(name, message):
    with pytest.raises(ParameterError, match=message):
        SbwConfig(controller=name)


def test_a_factory_is_called_and_the_resolved_name_is_the_path():
    ctrl = controllers.resolve("tests.sbw_eval.stack.plugin_fixture:make_clone")
    assert ctrl.name == "tests.sbw_eval.stack.plugin_fixture:make_clone"
    assert ctrl.compiled and ctrl.state_size == 1


def test_controller_spec_validates_its_fields():
    with pytest.raises(ParameterError, match="state_size"):
        FeelController(name="x", step=proposed_step, state_size=MAX_STATE + 1)
    with pytest.raises(ParameterError, match="params"):
        FeelController(name="x", step=proposed_step, params={"k": 1.0})
    too_many = FeelController(name="x", step=proposed_step, parameters=lambda p, c: np.ones(99))
    with pytest.raises(ParameterError, match="at most"):
        too_many.parameter_vector(SbwConfig())


def test_built_ins_declare_their_flags():
    assert BUILT_INS["proposed"].uses_update
    assert not BUILT_INS["proposed-no-update"].uses_update
    assert not BUILT_INS["position-error"].adapts_rack_stiffness
    assert BUILT_INS["rack-force"].state_size == 1


@pytest.mark.slow
def test_a_compiled_plug_in_reproduces_the_built_in_bit_for_bit():
    # the built-in law through a user's kernel copy: same numbers as the built-in kernel,
    # controller state (the rack-force low-pass) carried in K_CTRL_X
    inp = weave()
    built_in = simulate(SbwConfig(controller="rack-force", **ARM), inp)
    plug_in = simulate(SbwConfig(controller=CLONE, **ARM), inp)
    pd.testing.assert_frame_equal(floats(built_in), floats(plug_in))


@pytest.mark.slow
def test_a_plain_python_plug_in_gives_the_same_histories_slowly():
    inp = weave(0.15)
    built_in = simulate(SbwConfig(controller="position-error", **ARM), inp)
    plain = simulate(SbwConfig(controller=PYTHON_PE, **ARM), inp)
    diff = (floats(built_in) - floats(plain)).abs().max()
    assert diff.max() < 1e-9, diff.sort_values().tail()  # Python floats vs FMA contraction


@pytest.mark.slow
def test_the_example_runs_compiled_and_in_python_alike_and_in_a_mixed_batch():
    inp = weave(0.3)
    compiled = simulate(SbwConfig(controller=EXAMPLE, **ARM), inp)
    assert compiled["motor_torque_nm"].abs().max() > 0.1
    assert (compiled["rho_k"] == 1.0).all()  # no update
    python = simulate(SbwConfig(controller=EXAMPLE_PY, **ARM), weave(0.1))
    short = simulate(SbwConfig(controller=EXAMPLE, **ARM), weave(0.1))
    diff = (floats(short) - floats(python)).abs().max()
    assert diff.max() < 1e-9, diff.sort_values().tail()
    # a batch mixing the built-in kernel and a plug-in's runs each on its own kernel
    cfgs = [SbwConfig(controller=c, **ARM) for c in ("proposed", EXAMPLE)]
    both = simulate_batch(cfgs, [inp, inp])
    pd.testing.assert_frame_equal(floats(both[1]), floats(compiled))
    pd.testing.assert_frame_equal(floats(both[0]), floats(simulate(cfgs[0], inp)))


@pytest.mark.slow
def test_the_reference_loop_runs_a_plug_in():
    inp = weave(0.3)
    cfg = SbwConfig(controller=EXAMPLE, **ARM)
    diff = (floats(simulate(cfg, inp)) - floats(run_reference(cfg, inp))).abs().max()
    assert diff.max() < 1e-9, diff.sort_values().tail()


@pytest.mark.slow
def test_scenarios_and_the_road_env_take_an_import_path(tmp_path):
    import gymnasium as gym

    import envs  # noqa: F401  (registers the environments)
    from scenarios.schema import load_scenario

    text = (
        'name = "x"\nenv = "road"\nduration_s = 1.0\nseed = 0\n'
        f'controller = "{EXAMPLE}"\n[speed]\nkph = 40.0\n'
        '[[segments]]\nlength_m = 100.0\nsurface = "dry"\n[driver]\nname = "model-based"\n'
    )
    path = tmp_path / "s.toml"
    path.write_text(text)
    assert load_scenario(path).controller == EXAMPLE
    path.write_text(text.replace(EXAMPLE, "examples.nothing_here:X"))
    with pytest.raises(Exception, match=r"no module named 'examples\.nothing_here'"):
        load_scenario(path)  # the cause, not "unknown controller"
    env = gym.make("sbw/Road-v0", controller=EXAMPLE, duration_s=1.0)
    env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.array([0.2], dtype=np.float32))
    assert env.unwrapped.ego.config.controller == EXAMPLE
    assert np.isfinite(obs).all()


@pytest.mark.slow
def test_each_built_in_mode_runs_its_own_step() -> None:
    rng = np.random.default_rng(7)
    sig = rng.normal(size=N_SIG)
    sig[SIG_SAMPLE_TIME] = 1e-3
    a, b = rng.normal(size=20) * 0.01, rng.normal(size=31) * 0.01
    rho, p = np.ones(3), np.abs(rng.normal(size=16)) * 0.1
    assert list(MODE) == list(BUILT_INS) and sorted(MODE.values()) == list(range(len(MODE)))
    torques = {}
    for name, controller in BUILT_INS.items():
        x1, x2 = np.full(8, 0.1), np.full(8, 0.1)
        got = builtin_step.py_func(MODE[name], sig, a, b, rho, p, x1)
        want = controller.step(sig, a, b, rho, p, x2)
        assert got == want and np.array_equal(x1, x2), name
        torques.setdefault(controller.step, got[0])
    assert len(set(torques.values())) == len(torques)  # the steps tell themselves apart here
