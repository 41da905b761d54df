"""``pegboard/PegInsert-v0``: the action mapping, the F/T fusion, the shaped reward and the environment on the
real cell physics (seated, wedged, corrected, overloaded episodes; determinism; no privileged observation)."""

from __future__ import annotations

import ast
import dataclasses
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from scipy.linalg import expm  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from pegboard.execution import runtime as runtime_mod  # noqa: E402
from pegboard.execution.insertion import ENV_ID, register_envs  # noqa: E402
from pegboard.execution.insertion import spaces as spaces_mod  # noqa: E402
from pegboard.execution.insertion.env import (  # noqa: E402
    FEMALE_ID,
    MALE_ID,
    CaseDistribution,
    InsertionCase,
    PairShape,
    PegInsertEnv,
)
from pegboard.execution.insertion.reward import RewardWeights, shaped_reward  # noqa: E402
from pegboard.execution.insertion.spaces import (  # noqa: E402
    AXIS_EPS,
    DEPTH_LEAD_MAX_M,
    MAX_FUSION_SAMPLES,
    OBS_FORCE_SCALE_N,
    OBS_TORQUE_SCALE_NM,
    ROT_ENVELOPE_DEG,
    XY_ENVELOPE_M,
    XY_LEAD_MAX_M,
    XY_STEP_M,
    ActionMapping,
    PoseIncrement,
    ToolTarget,
    compose,
    fuse_wrenches,
    observation_bounds,
    rotation_vector,
)
from pegboard.model import SizeClass  # noqa: E402

DOWN = np.array([0, 0, 1, 0, 0, 0, 0], dtype=np.float32)
ALIGNED = {"shape": "circle", "size": "M", "clearance_mm": 0.5, "xy_error_mm": 0.0, "tilt_deg": 0.0,
           "yaw_error_deg": 0.0, "friction": 0.4}
ONE_PAIR = CaseDistribution(shapes=(PairShape.CIRCLE,), sizes=(SizeClass.M,))
"""Episodes of one (shape, size): one or three compiled cells, for tests that need no variety."""
WEDGED_XY_MM = 3.0
"""Far beyond the 0.25 mm radial clearance: the male lands on the rim."""


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _run(env: PegInsertEnv, policy, *, seed: int = 0, options: dict | None = None, limit: int = 200):  # type: ignore[no-untyped-def]
    """Run one episode; returns (observations, rewards, last info, terminated, truncated)."""
    obs, _ = env.reset(seed=seed, options=options)
    observations, rewards = [obs], []
    for k in range(limit):
        obs, r, term, trunc, info = env.step(np.asarray(policy(k), dtype=np.float32))
        observations.append(obs)
        rewards.append(r)
        if term or trunc:
            return observations, rewards, info, term, trunc
    raise AssertionError("episode did not end within the test's limit")


@pytest.fixture(scope="module")
def env() -> PegInsertEnv:
    """One environment for the module: its compiled cells are reused across tests (as in training)."""
    return PegInsertEnv(max_steps=30)


# ------------------------------------------------------------------------------------------ action mapping
def test_action_mapping_scales_and_bounds() -> None:
    inc = ActionMapping().increment([0.5, -1.0, 0.25, 1.0, 0.0, 0.0, 2.0])
    assert inc.dxy_m == pytest.approx((0.0005, -0.001))
    assert inc.ddepth_m == pytest.approx(0.25 * spaces_mod.DEPTH_STEP_M)
    np.testing.assert_allclose(inc.rotvec_tool, [0.0, 0.0, math.radians(1.0)])
    # Out-of-range components are clipped to the box: never more than 1 mm or 1 degree per step.
    big = ActionMapping().increment([5.0, -7.0, 3.0, -9.0, 1.0, 1.0, 0.0])
    assert big.dxy_m == pytest.approx((XY_STEP_M, -XY_STEP_M))
    assert np.linalg.norm(big.rotvec_tool) == pytest.approx(math.radians(1.0))
    with pytest.raises(ValueError, match="shape"):
        ActionMapping().increment([0.0] * 6)
    with pytest.raises(ValueError, match="non-finite"):
        ActionMapping().increment([0.0, math.nan, 0, 0, 0, 0, 0])


def test_rotation_axis_is_normalised_and_a_null_axis_means_no_rotation() -> None:
    for scale in (1e-3, 1.0, 40.0):
        w = rotation_vector(0.5, scale * np.array([1.0, 2.0, -2.0]))
        np.testing.assert_allclose(w, math.radians(0.5) * np.array([1.0, 2.0, -2.0]) / 3.0, atol=1e-15)
    assert not rotation_vector(1.0, [0.0, 0.0, 0.0]).any()
    assert not rotation_vector(1.0, [AXIS_EPS / 10, 0.0, 0.0]).any()
    with pytest.raises(ValueError, match="3 components"):
        rotation_vector(1.0, [1.0, 0.0])


def test_composition_is_right_multiplication_by_the_exponential_map() -> None:
    rng = np.random.default_rng(7)
    r_t = Rotation.from_rotvec(rng.normal(size=3))
    for _ in range(5):
        w = rotation_vector(rng.uniform(-1, 1), rng.normal(size=3))
        expected = r_t.as_matrix() @ expm(_skew(w))
        np.testing.assert_allclose(compose(r_t, w).as_matrix(), expected, atol=1e-12)
    # Tool frame: a rotation about the tool's own z keeps the tool's z axis where it was.
    down = Rotation.from_euler("x", 180, degrees=True)
    spun = compose(down, rotation_vector(1.0, [0.0, 0.0, 1.0]))
    np.testing.assert_allclose(spun.as_matrix()[:, 2], [0.0, 0.0, -1.0], atol=1e-12)


def test_a_step_split_into_equal_parts_composes_to_the_full_step() -> None:
    inc = ActionMapping().increment([0.3, -0.2, 0.7, 0.9, 0.2, -1.0, 0.4])
    start = Rotation.from_euler("x", 180, degrees=True)
    rot = start
    for _ in range(10):
        rot = compose(rot, inc.scaled(0.1).rotvec_tool)
    np.testing.assert_allclose(rot.as_matrix(), compose(start, inc.rotvec_tool).as_matrix(), atol=1e-12)


def test_tool_target_caps_its_lead_and_stays_in_the_envelope() -> None:
    down = Rotation.from_euler("x", 180, degrees=True)
    origin = np.array([0.3, 0.0, 0.1])
    target = ToolTarget(origin, down)
    lateral = PoseIncrement((XY_STEP_M, 0.0), 0.0, (0.0, 0.0, 0.0))
    deeper = PoseIncrement((0.0, 0.0), 0.002, (0.0, 0.0, 0.0))
    for _ in range(10):  # the measured TCP stays put (stuck in contact): the lead saturates
        target.apply(lateral, origin, down)
        target.apply(deeper, origin, down)
    assert target.pos[0] - origin[0] == pytest.approx(XY_LEAD_MAX_M)
    assert origin[2] - target.pos[2] == pytest.approx(DEPTH_LEAD_MAX_M)
    for _ in range(40):  # the TCP follows the target: the envelope around the hand-off pose caps it
        target.apply(lateral, target.pos, down)
    assert np.linalg.norm(target.pos[:2] - origin[:2]) == pytest.approx(XY_ENVELOPE_M)
    twist = PoseIncrement((0.0, 0.0), 0.0, (math.radians(1.0), 0.0, 0.0))
    for _ in range(30):
        target.apply(twist, target.pos, target.rot)
    assert (down.inv() * target.rot).magnitude() == pytest.approx(math.radians(ROT_ENVELOPE_DEG))
    np.testing.assert_allclose(np.linalg.norm(target.quat), 1.0)


# ------------------------------------------------------------------------------------------ observation
def _sample(force: tuple[float, float, float], torque: tuple[float, float, float]) -> SimpleNamespace:
    return SimpleNamespace(force=force, torque=torque)


def test_fusion_is_the_scaled_mean_and_absolute_peak() -> None:
    samples = [_sample((1.0, -6.0, 12.0), (0.1, 0.0, -0.4)), _sample((3.0, 2.0, 0.0), (-0.3, 0.2, 0.0))]
    obs = fuse_wrenches(samples)
    assert obs.shape == (12,) and obs.dtype == np.float32
    scale = np.array([OBS_FORCE_SCALE_N] * 3 + [OBS_TORQUE_SCALE_NM] * 3)
    np.testing.assert_allclose(obs[:6], np.array([2.0, -2.0, 6.0, -0.1, 0.1, -0.2]) / scale, rtol=1e-6)
    np.testing.assert_allclose(obs[6:], np.array([3.0, 6.0, 12.0, 0.3, 0.2, 0.4]) / scale, rtol=1e-6)
    with pytest.raises(ValueError, match="1 to 20"):
        fuse_wrenches(np.zeros((MAX_FUSION_SAMPLES + 1, 6)))
    with pytest.raises(ValueError, match="1 to 20"):
        fuse_wrenches([])


def test_observation_scales_are_the_cells_sensor_limits() -> None:
    # 1.0 in the observation means "at the cell's F/T safety threshold"; bounds are the sensor's clip range.
    assert OBS_FORCE_SCALE_N == runtime_mod.SAFETY_FORCE_N
    assert OBS_TORQUE_SCALE_NM == runtime_mod.SAFETY_TORQUE_NM
    assert spaces_mod.FT_FORCE_RANGE_N == runtime_mod.FT_FORCE_RANGE_N
    assert spaces_mod.FT_TORQUE_RANGE_NM == runtime_mod.FT_TORQUE_RANGE_NM
    low, high = observation_bounds()
    clipped = [_sample((300.0, -300.0, 300.0), (30.0, -30.0, 30.0))]
    obs = fuse_wrenches(clipped)
    assert (obs >= low).all() and (obs <= high).all()
    assert np.isclose(obs, high).sum() == 10 and np.isclose(obs, low).sum() == 2


def test_the_shared_interface_module_stays_on_the_robot_side() -> None:
    # The insert skill will import spaces.py: it must pass the same static rule as the skills.
    path = Path(spaces_mod.__file__)
    tree = ast.parse(path.read_text(encoding="utf-8"))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not {m for m in imported if m and m.startswith("pegboard")}, imported
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    names |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert not names & {"part_pos", "part_yaw", "part_tilt_deg", "body_id", "cell", "runtime", "scene", "oracle"}


# ------------------------------------------------------------------------------------------ reward
def test_shaped_reward_terms() -> None:
    w = RewardWeights()
    mean = np.array([0.0, 0.0, 10.0, 0.0, 1.0, 0.0])
    peak = np.array([1.0, 0.0, -20.0, 0.0, 2.0, 0.0])
    t = shaped_reward(w, depth_gain_mm=2.0, xy_error_mm=1.0, mean_wrench=mean, peak_wrench=peak, seated=True,
                      overload=False)
    assert t.depth == pytest.approx(2.0 * w.depth_per_mm)
    assert t.align == pytest.approx(w.align * math.exp(-w.align_alpha_per_mm2))
    penalty = w.force_sq_per_n2 * 100 + w.torque_sq_per_nm2 * 1 + w.peak_per_unit * 20
    assert t.force == pytest.approx(-w.force * penalty)
    assert t.seated == w.seated and t.overload == 0.0
    assert t.total == pytest.approx(t.depth + t.align + t.force + t.seated)
    bad = shaped_reward(w, depth_gain_mm=0.0, xy_error_mm=0.0, mean_wrench=np.zeros(6), peak_wrench=np.zeros(6),
                        seated=False, overload=True)
    assert bad.total == pytest.approx(w.align - w.overload_penalty)


def test_the_grasp_terms_count_only_slip_and_pivot_and_are_off_by_default() -> None:
    zeros = {"depth_gain_mm": 0.0, "xy_error_mm": 0.0, "mean_wrench": np.zeros(6), "peak_wrench": np.zeros(6),
             "seated": False, "overload": False}
    assert shaped_reward(RewardWeights(), **zeros, grasp_slip_mm=3.0, grasp_pivot_deg=10.0).grasp == 0.0
    w = RewardWeights(grasp_slip_per_mm=0.2, grasp_pivot_per_deg=0.1)
    t = shaped_reward(w, **zeros, grasp_slip_mm=3.0, grasp_pivot_deg=10.0)
    assert t.grasp == pytest.approx(-(0.2 * 3.0 + 0.1 * 10.0))
    assert t.total == pytest.approx(t.align + t.grasp)
    # A male that moved back up the fingers or straightened is not rewarded for it.
    assert shaped_reward(w, **zeros, grasp_slip_mm=-2.0, grasp_pivot_deg=-1.0).grasp == 0.0


# ------------------------------------------------------------------------------------------ cases
def test_grasp_offsets_are_drawn_only_from_a_nonzero_range_and_leave_the_other_draws() -> None:
    plain = CaseDistribution(xy_error_mm=(0.0, 8.0))
    offset = CaseDistribution(xy_error_mm=(0.0, 8.0), grasp_offset_mm=(1.0, 3.0))
    cases = [(plain.sample(np.random.default_rng(k)), offset.sample(np.random.default_rng(k))) for k in range(40)]
    assert all(a.grasp_offset_mm == 0.0 for a, _ in cases)
    assert all(1.0 <= abs(b.grasp_offset_mm) <= 3.0 for _, b in cases)
    assert {math.copysign(1, b.grasp_offset_mm) for _, b in cases} == {-1, 1}
    # The offset is drawn last: every other field is the one the distribution without it draws.
    assert all(dataclasses.replace(b, grasp_offset_mm=0.0) == a for a, b in cases)
    with pytest.raises(ValueError, match="grasp_offset_mm"):
        InsertionCase(grasp_offset_mm=5.0)
    with pytest.raises(ValueError, match="grasp_offset_mm"):
        CaseDistribution(grasp_offset_mm=(0.0, 6.0))


def test_case_options_are_validated() -> None:
    dist = CaseDistribution()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="unknown keys"):
        dist.sample(rng, {"xy_err": 1.0})
    with pytest.raises(ValueError, match="clearance_mm"):
        InsertionCase(clearance_mm=5.0)
    with pytest.raises(ValueError, match="tilt_deg"):
        InsertionCase(tilt_deg=30.0)
    with pytest.raises(ValueError, match="size"):
        InsertionCase(size="XL")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="range"):
        CaseDistribution(xy_error_mm=(2.0, 1.0))
    assert InsertionCase(size=22).size is SizeClass.L  # type: ignore[arg-type]
    assert InsertionCase(shape="gear").shape is PairShape.GEAR  # type: ignore[arg-type]


def test_fixed_fields_do_not_shift_the_other_draws() -> None:
    dist = CaseDistribution(xy_error_mm=(0.0, 8.0))
    free = dist.sample(np.random.default_rng(3))
    fixed = dist.sample(np.random.default_rng(3), {"xy_error_mm": 6.0, "shape": "square"})
    assert fixed.xy_error_mm == 6.0 and fixed.shape is PairShape.SQUARE
    assert fixed.xy_error_dir_deg == free.xy_error_dir_deg and fixed.tilt_deg == free.tilt_deg


# ------------------------------------------------------------------------------------------ environment
def test_check_env_passes() -> None:
    check_env(PegInsertEnv(distribution=ONE_PAIR, max_steps=5), skip_render_check=True)


def test_registration_is_explicit_lazy_and_idempotent() -> None:
    code = (
        "import sys, gymnasium, pegboard, pegboard.execution.insertion as ins\n"
        f"assert {ENV_ID!r} not in gymnasium.registry\n"
        "ins.register_envs(); ins.register_envs()\n"
        f"assert gymnasium.registry[{ENV_ID!r}].entry_point == ins.ENTRY_POINT\n"
        "assert 'pegboard.execution.insertion.env' not in sys.modules and 'mujoco' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
    register_envs()
    made = gym.make(ENV_ID, max_steps=3, distribution=ONE_PAIR)
    try:
        assert isinstance(made.unwrapped, PegInsertEnv)
        obs, _ = made.reset(seed=0)
        assert made.observation_space.contains(obs)
    finally:
        made.close()


def test_same_seed_same_observation(env: PegInsertEnv) -> None:
    first, info1 = env.reset(seed=11)
    for _ in range(3):
        env.step(env.action_space.sample())
    again, info2 = env.reset(seed=11)
    np.testing.assert_array_equal(first, again)
    assert info1["case"] == info2["case"]
    fresh = PegInsertEnv(max_steps=30)
    np.testing.assert_array_equal(fresh.reset(seed=11)[0], first)
    other = env.reset(seed=12)[1]["case"]
    assert other != info1["case"]
    # The whole trajectory under one action sequence repeats, not just the first observation.
    runs = [_run(env, lambda k: [0.3, -0.2, 0.8, 0.5, 0.0, 1.0, 0.0], seed=5)[:2] for _ in range(2)]
    np.testing.assert_array_equal(np.array(runs[0][0]), np.array(runs[1][0]))
    assert runs[0][1] == runs[1][1]


def test_aligned_male_pushed_straight_down_seats(env: PegInsertEnv) -> None:
    observations, rewards, info, term, trunc = _run(env, lambda k: DOWN, options=ALIGNED)
    assert term and not trunc and info["seated"] and info["is_success"] and info["failure"] == ""
    assert info["reward_terms"]["seated"] == env.weights.seated
    assert info["depth_mm"] > 24.0 and info["seated_fraction"] >= 0.96
    # 25 mm at 2 mm per step, from a ~2.5 mm hand-off gap.
    assert 12 <= len(rewards) <= 16
    assert sum(rewards) > 25 * env.weights.depth_per_mm
    assert all(env.observation_space.contains(o) for o in observations)


@pytest.mark.parametrize("shape", ["hexagon", "square", "gear"])
def test_every_pair_shape_seats_when_aligned(env: PegInsertEnv, shape: str) -> None:
    *_, info, term, _ = _run(env, lambda k: DOWN, options={**ALIGNED, "shape": shape})
    assert term and info["seated"]


def test_xy_error_without_lateral_moves_wedges_on_the_rim(env: PegInsertEnv) -> None:
    opts = {**ALIGNED, "xy_error_mm": WEDGED_XY_MM, "xy_error_dir_deg": 0.0}
    observations, rewards, info, term, trunc = _run(env, lambda k: DOWN, options=opts)
    assert trunc and not term and not info["seated"] and info["is_success"] is False
    assert info["depth_mm"] < 0.5 and len(rewards) == env.max_steps
    # The sensor reads the push on the rim: ~16 N up (the capped depth lead through 2000 N/m).
    assert 10.0 < observations[-1][2] * OBS_FORCE_SCALE_N < 20.0


def test_lateral_moves_towards_the_opening_then_down_seat(env: PegInsertEnv) -> None:
    # The female is 3 mm off along +y: three full +y steps (1 mm each) put the male over it.
    opts = {**ALIGNED, "xy_error_mm": WEDGED_XY_MM, "xy_error_dir_deg": 90.0}
    *_, info, term, _ = _run(env, lambda k: [0, 1, 0, 0, 0, 0, 0] if k < 3 else DOWN, options=opts)
    assert term and info["seated"]


def test_yaw_correction_about_the_tool_axis_seats_a_turned_square(env: PegInsertEnv) -> None:
    opts = {**ALIGNED, "shape": "square", "yaw_error_deg": 3.0}
    *_, info, _, _ = _run(env, lambda k: DOWN, options=opts)
    assert not info["seated"]
    # The tool's z points down, so -3 degrees about tool z turns the male +3 degrees about the table's z.
    *_, info, term, _ = _run(env, lambda k: [0, 0, 0, -1, 0, 0, 1] if k < 3 else DOWN, options=opts)
    assert term and info["seated"]


def test_the_cells_ft_limit_ends_the_episode(env: PegInsertEnv) -> None:
    low_limit = PegInsertEnv(max_steps=30, safety_force_n=8.0,
                             distribution=ONE_PAIR)
    opts = {**ALIGNED, "xy_error_mm": WEDGED_XY_MM}
    _, rewards, info, term, _ = _run(low_limit, lambda k: DOWN, options=opts)
    assert term and info["failure"] == "overload" and not info["is_success"]
    assert "F/T limit exceeded" in info["overload"]
    assert info["reward_terms"]["overload"] == -low_limit.weights.overload_penalty
    assert len(rewards) < 30


def test_observation_is_the_fusion_of_the_steps_ft_samples_and_nothing_else(env: PegInsertEnv) -> None:
    env.reset(seed=4, options={**ALIGNED, "xy_error_mm": 1.0})
    for action in ([0.5, 0, 0.6, 0, 0, 0, 0], DOWN, DOWN):
        obs, *_ = env.step(np.asarray(action, dtype=np.float32))
        rt = env.runtime
        assert rt is not None
        np.testing.assert_array_equal(obs, fuse_wrenches(rt.ft_log[-env.samples_per_step:]))


def test_different_truth_same_ft_gives_the_same_observation(env: PegInsertEnv) -> None:
    # Hovering in free space the F/T samples do not depend on where the female is, so neither may the
    # observation: the privileged XY error is in info, never in the observation.
    hover = [np.array([0.5, -0.5, 0, 0.3, 1, 0, 0], dtype=np.float32)] * 3
    trajectories = []
    for err in (0.0, 4.0):
        obs, info = env.reset(seed=9, options={**ALIGNED, "xy_error_mm": err})
        seen = [obs]
        for a in hover:
            obs, _, _, _, info = env.step(a)
            seen.append(obs)
        trajectories.append((np.array(seen), info["xy_error_mm"]))
    np.testing.assert_array_equal(trajectories[0][0], trajectories[1][0])
    assert abs(trajectories[0][1] - trajectories[1][1]) > 1.0


def test_an_offset_grasp_holds_the_male_off_the_tcp_axis_over_the_female(env: PegInsertEnv) -> None:
    seen = {}
    for off in (0.0, 3.0, -3.0):
        _, info = env.reset(seed=2, options={**ALIGNED, "grasp_offset_mm": off})
        cell = env.runtime.cell  # type: ignore[union-attr]
        in_tool = cell.tcp_rot().T @ (cell.part_pos(MALE_ID) - cell.tcp_pos()) * 1000
        seen[off] = in_tool
        # Along the pads (tool X) by the offset; the female followed, so the male is still over its axis.
        assert in_tool[0] == pytest.approx(off, abs=0.05) and abs(in_tool[1]) < 0.05
        assert info["xy_error_mm"] == pytest.approx(0.0, abs=0.05) and info["case"]["grasp_offset_mm"] == off
    assert seen[3.0][2] == pytest.approx(seen[0.0][2], abs=0.05)  # held at the same height


def test_the_grasp_term_pays_for_a_male_slid_up_the_fingers(env: PegInsertEnv) -> None:
    graspy = PegInsertEnv(max_steps=5, distribution=ONE_PAIR,
                          weights=RewardWeights(grasp_slip_per_mm=0.2, grasp_pivot_per_deg=0.1))
    _, info = graspy.reset(seed=4, options=ALIGNED)
    still = graspy.step(np.zeros(7, dtype=np.float32))[4]
    assert still["reward_terms"]["grasp"] == pytest.approx(0.0, abs=0.02)
    cell = graspy.runtime.cell  # type: ignore[union-attr]
    adr = cell.parts[MALE_ID].qpos_adr
    cell.data.qpos[adr + 2] += 0.002  # the male 2 mm further up between the pads: the fingers slid down it
    mujoco.mj_forward(cell.model, cell.data)
    moved = graspy.step(np.zeros(7, dtype=np.float32))[4]
    assert moved["grasp_height_mm"] == pytest.approx(info["grasp_height_mm"] - 2.0, abs=0.1)
    assert moved["reward_terms"]["grasp"] == pytest.approx(-0.2 * 2.0, abs=0.05)
    # The default weights (the shipped policy's reward) leave it out.
    env.reset(seed=4, options=ALIGNED)
    assert env.step(np.zeros(7, dtype=np.float32))[4]["reward_terms"]["grasp"] == 0.0


def test_options_build_the_requested_clearance_and_friction(env: PegInsertEnv) -> None:
    for clearance in (0.5, 1.0, 2.0):
        env.reset(seed=0, options={**ALIGNED, "clearance_mm": clearance, "friction": 0.25})
        rt = env.runtime
        assert rt is not None
        male, female = rt.cell.parts[MALE_ID], rt.cell.parts[FEMALE_ID]
        assert female.geometry.opening_m is not None
        assert (female.geometry.opening_m - male.entry.nominal_mm / 1000) * 1000 == pytest.approx(clearance)
        np.testing.assert_allclose(rt.cell.model.geom_friction[list(male.geom_ids), 0], 0.25)
    env.reset(seed=0, options={**ALIGNED, "tilt_deg": 2.0})
    rt = env.runtime
    assert rt is not None and rt.cell.part_tilt_deg(MALE_ID) == pytest.approx(2.0, abs=0.3)


def test_step_after_the_end_raises(env: PegInsertEnv) -> None:
    _run(env, lambda k: DOWN, options=ALIGNED)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(DOWN)


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["circle", "hexagon", "square", "gear"])
@pytest.mark.parametrize("size", ["S", "M", "L"])
@pytest.mark.parametrize("clearance", [0.5, 1.0, 2.0])
def test_grid_of_aligned_cases_seats(shape: str, size: str, clearance: float) -> None:
    env = PegInsertEnv(max_steps=30)
    *_, info, term, _ = _run(env, lambda k: DOWN, options={**ALIGNED, "shape": shape, "size": size,
                                                           "clearance_mm": clearance})
    assert term and info["seated"]
