"""The CALVIN-mirror play desk: variants, cameras, determinism, the 34 subtask oracles and the experts."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pytest
from maniskill_dda.tasks import TASKS, get_task
from maniskill_dda.tasks.calvin.base import STAND_HALF_WIDTH
from maniskill_dda.tasks.calvin.constants import (
    BLOCK_HALF,
    DESK_X,
    DESK_Y,
    DRAWER_DEPTH,
    DRAWER_TRAVEL,
    DRAWER_WIDTH,
    SLIDER_TRAVEL,
    SWITCH_TRAVEL,
    TRAY_FLOOR_TOP,
    VARIANTS,
)
from maniskill_dda.tasks.calvin.experts import EXPERTS, prepare_subtask
from maniskill_dda.tasks.calvin.fixtures import drawer_tray_interior, slider_door_centre_y
from maniskill_dda.tasks.calvin.play_table import PlayTableEnv
from maniskill_dda.tasks.calvin.subtasks import SUBTASK_NAMES, SUBTASKS, BlockState, SceneSnapshot, valid_subtasks
from maniskill_dda.tasks.common.poses import place_block, yaw_of
from maniskill_dda.tasks.common.registry import FAMILIES

from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.data.expert import run_expert

TASK = "CALVIN-PlayTable-v1"
XDIST_GROUP_BY = "name"  # the per-subtask tests spread over the workers; `envs` is cheap to remake (conftest)


@pytest.fixture(scope="module")
def envs():
    """One state-only env per variant, made on first use and reused (with its keypose executor)."""
    made: dict = {}

    def get(variant: str = "A"):
        if variant not in made:
            env = gym.make(TASK, env_variant=variant, obs_mode="state_dict", render_every_step=False)
            made[variant] = (env, KeyposeExecutor(env))
        return made[variant]

    yield get
    for env, _ in made.values():
        env.close()


# ----------------------------------------------------------------------------- registration and scene
def test_registered_in_its_own_family():
    """The play table is registered in the calvin family, documented, and out of the RLBench table."""
    assert TASK in FAMILIES["calvin"] and TASK not in TASKS  # the RLBench tools' table stays RLBench-only
    assert get_task(TASK) is PlayTableEnv and TASK in gym.registry
    doc = PlayTableEnv.__doc__
    assert all(s in doc for s in ("**Task Description:**", "**Randomizations:**", "**Success Conditions:**"))
    assert PlayTableEnv.available_cameras == ("static", "gripper")


def test_bad_arguments_are_clear_errors():
    """An unknown environment variant or camera is a ValueError that says what to choose."""
    with pytest.raises(ValueError, match="env_variant"):
        gym.make(TASK, env_variant="E")
    with pytest.raises(ValueError, match="unknown camera.*choose from"):
        gym.make(TASK, cameras=("static", "front"))


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_each_variant_renders_both_cameras_with_finite_xyz(variant):
    """Every variant builds, and both cameras render a real picture with finite points on the desk."""
    env = gym.make(TASK, env_variant=variant, obs_mode="rgb+depth+segmentation", render_every_step=False,
                   static_size=48, gripper_size=32)
    try:
        env.reset(seed=3)
        base = env.unwrapped
        assert base.env_variant == variant
        obs = base.posed_observation()
        assert set(obs.cameras) == {"static", "gripper"}
        for name, size in (("static", 48), ("gripper", 32)):
            view = obs.cameras[name]
            assert view.rgb.shape[:2] == (size, size)
            assert np.isfinite(view.xyz).all() and view.rgb.std() > 5  # a real picture, not a blank one
        # the static camera looks at the desk: a good part of its points lie on it or on what stands on it
        xyz = obs.cameras["static"].xyz.reshape(-1, 3)
        on_desk = ((xyz[:, 0] > DESK_X[0]) & (xyz[:, 0] < DESK_X[1]) & (np.abs(xyz[:, 1]) < DESK_Y[1])
                   & (xyz[:, 2] > -0.01) & (xyz[:, 2] < 0.3))
        assert on_desk.mean() > 0.3
        assert obs.instruction == base.instruction and base.instruction in SUBTASKS[base.subtask].instructions
    finally:
        env.close()


def test_variants_differ_in_fixture_positions_and_desk(envs):
    """A-D differ pairwise in desk colour and in where every fixture stands; no fixtures overlap."""
    positions, colours = {}, {}
    for v in sorted(VARIANTS):
        env, _ = envs(v)
        env.reset(seed=0)
        positions[v] = env.unwrapped.fixture_positions()
        colours[v] = env.unwrapped.desk_colors()[0]
        # the footprints of the fixtures on the desk do not overlap, and none lies in the drawer's lane (the
        # lane's width plus the pushing hand's) or over the drawer's housing under the desk
        lay = VARIANTS[v]
        rects = env.unwrapped.footprints()
        lane = (DESK_X[0], DESK_X[0] + DRAWER_DEPTH, lay.drawer_y - DRAWER_WIDTH / 2, lay.drawer_y + DRAWER_WIDTH / 2)
        for i in range(len(rects)):
            for b in rects[i + 1:] + [lane]:
                a = rects[i]
                assert a[1] <= b[0] or b[1] <= a[0] or a[3] <= b[2] or b[3] <= a[2], (v, a, b)
        # the open tray and the hand gripping its knob (0.105 m either side) pass beside the robot's stand
        assert abs(lay.drawer_y) - 0.105 > STAND_HALF_WIDTH, v
    variants = sorted(VARIANTS)
    for i, a in enumerate(variants):
        for b in variants[i + 1:]:
            assert colours[a] != colours[b]
            for fixture in ("slider", "drawer", "button", "switch"):
                assert np.linalg.norm(positions[a][fixture] - positions[b][fixture]) > 0.05, (a, b, fixture)


def test_same_seed_same_scene(envs):
    """The same seed gives the same scene and subtask; blocks start apart on the desk; the subtask is valid."""
    env, _ = envs("B")
    env.reset(seed=7)
    base = env.unwrapped
    a, task_a, instr_a = base.get_state().cpu().numpy(), base.subtask, base.instruction
    snap_a = base.snapshot()
    env.reset(seed=8)
    b = base.get_state().cpu().numpy()
    env.reset(seed=7)
    assert np.allclose(base.get_state().cpu().numpy(), a)
    assert (base.subtask, base.instruction) == (task_a, instr_a) and base.snapshot() == snap_a
    assert not np.allclose(a, b)
    # blocks start on the desk, apart from one another, and the drawn subtask is valid
    for seed in range(4):
        env.reset(seed=seed)
        snap = base.snapshot()
        assert all(s.support == "table" for s in snap.blocks.values())
        xy = np.array([s.position[:2] for s in snap.blocks.values()])
        assert min(np.linalg.norm(xy[i] - xy[j]) for i in range(3) for j in range(i + 1, 3)) >= 0.1
        assert base.subtask in valid_subtasks(snap)


# ----------------------------------------------------------------------------- oracles
def _hold(base: PlayTableEnv, name: str) -> None:
    """Put block `name` between the (partly closed) fingers at the TCP."""
    q = base.agent.robot.get_qpos().clone()
    q[0, 7:] = 0.02
    base.agent.robot.set_qpos(q)
    place_block(base.blocks[name], base.tcp_position(), 0.0)


def _slider_spot(base: PlayTableEnv) -> np.ndarray:
    """A spot on the shelf floor not behind the door (cabinet frame y on the open side)."""
    pos, _ = base.pose_of(base.slider)
    side = 0.1 if slider_door_centre_y(base.slider_q) < 0 else -0.1
    return pos + np.array([0.07, side, 0.0])


def _drawer_spot(base: PlayTableEnv) -> np.ndarray:
    pos, _ = base.pose_of(base.tray_link)
    lo, hi = drawer_tray_interior()
    return pos + np.array([(lo[0] + hi[0]) / 2, 0.0, TRAY_FLOOR_TOP])


def _put(base: PlayTableEnv, name: str, spot: np.ndarray, yaw: float = 0.0) -> None:
    place_block(base.blocks[name], spot + np.array([0.0, 0.0, BLOCK_HALF[name][2] + 0.0005]), yaw)


def _shift(base: PlayTableEnv, name: str, dy: float = 0.0, dyaw: float = 0.0) -> None:
    pos, quat = base.pose_of(base.blocks[name])
    place_block(base.blocks[name], pos + np.array([0.0, dy, 0.0]), yaw_of(quat) + dyaw)


def _restart(base: PlayTableEnv) -> None:
    base.set_subtask(base.subtask)


def _setups(name: str) -> tuple[Callable, Callable, Callable]:
    """(prepare the start state, set a successful end state, set a wrong end state) for subtask `name`."""
    nothing = _restart
    if name in ("open_drawer", "close_drawer"):
        s = 1 if name == "open_drawer" else -1
        return nothing, lambda b: b.set_drawer(b.drawer_q + s * 0.15), lambda b: b.set_drawer(b.drawer_q + s * 0.05)
    if name.startswith("move_slider"):
        s = 1 if name.endswith("left") else -1
        return (nothing, lambda b: b.set_slider(b.slider_q + s * 0.18),
                lambda b: b.set_slider(b.slider_q + s * 0.08))
    if name.endswith("lightbulb"):
        on = name == "turn_on_lightbulb"
        return (nothing, lambda b: b.set_switch(SWITCH_TRAVEL if on else 0.0),
                lambda b: b.set_switch(0.3 * SWITCH_TRAVEL if on else 0.7 * SWITCH_TRAVEL))
    if name.endswith("led"):
        return nothing, lambda b: b.set_led(not b.led_on), lambda b: b.set_led(b.led_on)
    c = SUBTASKS[name].block
    if name.startswith("lift_"):
        place = name.rsplit("_", 1)[1]

        def prepare(b):
            if place == "slider":
                _put(b, c, _slider_spot(b))
            elif place == "drawer":
                b.set_drawer(DRAWER_TRAVEL - 0.01)
                _put(b, c, _drawer_spot(b))
            _restart(b)

        def up_without_gripper(b):  # well above its start, but not between the fingers
            pos, _ = b.pose_of(b.blocks[c])
            place_block(b.blocks[c], pos + [0, 0, 0.10], 0.0)
        return prepare, lambda b: _hold(b, c), up_without_gripper
    if name.startswith("place_in"):
        place = name.rsplit("_", 1)[1]

        def prepare(b):
            b.set_drawer(DRAWER_TRAVEL - 0.01)
            _hold(b, "red")
            _restart(b)
        spot = _slider_spot if place == "slider" else _drawer_spot
        return (prepare, lambda b: _put(b, "red", spot(b)),
                lambda b: _put(b, "red", np.array([-0.2, 0.0, 0.0])))
    if name.startswith("push_") and name != "push_into_drawer":
        s = 1 if name.endswith("left") else -1
        return nothing, lambda b: _shift(b, c, dy=s * 0.12), lambda b: _shift(b, c, dy=-s * 0.12)
    if name.startswith("rotate_"):
        s = 1 if name.endswith("left") else -1
        return nothing, lambda b: _shift(b, c, dyaw=s * np.pi / 2), lambda b: _shift(b, c, dyaw=-s * np.pi / 2)
    if name == "stack_block":
        def on_red(b):
            pos, _ = b.pose_of(b.blocks["red"])
            _put(b, "pink", pos + [0, 0, BLOCK_HALF["red"][2]])
        return nothing, on_red, lambda b: _put(b, "pink", b.pose_of(b.blocks["red"])[0] * [1, 1, 0] + [0, 0.07, 0])
    if name == "unstack_block":
        def prepare(b):
            pos, _ = b.pose_of(b.blocks["red"])
            _put(b, "pink", pos + [0, 0, BLOCK_HALF["red"][2]])
            _restart(b)
        return (prepare, lambda b: _put(b, "pink", b.pose_of(b.blocks["red"])[0] * [1, 1, 0] + [0, 0.08, 0]),
                lambda b: _shift(b, "pink", dy=0.01))
    assert name == "push_into_drawer"

    def prepare(b):
        b.set_drawer(DRAWER_TRAVEL - 0.01)
        _restart(b)
    return prepare, lambda b: _put(b, "blue", _drawer_spot(b)), lambda b: _shift(b, "blue", dy=0.05)


def test_there_are_34_subtasks_with_paraphrases():
    """CALVIN's 34 subtasks, each with at least three distinct paraphrases."""
    assert len(SUBTASK_NAMES) == 34 == PlayTableEnv.num_variations
    for name in SUBTASK_NAMES:
        texts = SUBTASKS[name].instructions
        assert len(texts) >= 3 and len(set(texts)) == len(texts), name


@pytest.mark.parametrize("name", SUBTASK_NAMES)
def test_oracle_false_at_start_true_at_success_false_when_wrong(name, envs):
    """Each oracle: False at the start, True for a successful end state, False for a wrong one."""
    env, _ = envs("A")
    base = env.unwrapped
    prepare, succeed, wrong = _setups(name)
    for end, expected in ((succeed, True), (wrong, False)):
        env.reset(seed=11, options={"subtask": name})
        prepare(base)
        assert base.subtask == name and not base._success(), f"{name}: success at the start"
        end(base)
        assert base._success() is expected, f"{name}: expected {expected} for the {end.__name__} end state"


def test_a_lift_from_the_shelf_needs_less_rise_than_one_from_the_desk():
    """As in CALVIN's task file: a held block is lifted from the slider's shelf once it is 0.03 m
    above its start, from the desk or the drawer once it is 0.05 m above."""
    for place, threshold in (("table", 0.05), ("drawer", 0.05), ("slider", 0.03)):
        name = f"lift_red_block_{place}"
        start = BlockState(position=(0.0, 0.0, 0.1), quat=(1.0, 0.0, 0.0, 0.0), support=place)
        for rise, expected in ((threshold - 0.005, False), (threshold + 0.005, True)):
            end = BlockState(position=(0.0, 0.0, 0.1 + rise), quat=(1.0, 0.0, 0.0, 0.0), support=None, held=True)
            a, b = (SceneSnapshot(drawer=0.2, slider=0.0, led=False, bulb=False, blocks={"red": s})
                    for s in (start, end))
            assert SUBTASKS[name].oracle(a, b) is expected, (name, rise)


def test_valid_subtasks_follow_the_state(envs):
    """The preconditions follow the fixture states and what the gripper holds."""
    env, _ = envs("A")
    base = env.unwrapped
    env.reset(seed=2, options={"subtask": "open_drawer"})
    base.set_drawer(0.0)
    base.set_slider(0.0)
    base.set_led(False)
    base.set_switch(SWITCH_TRAVEL)
    valid = valid_subtasks(base.snapshot())
    assert {"open_drawer", "move_slider_left", "turn_on_led", "turn_off_lightbulb", "stack_block"} <= set(valid)
    assert not {"close_drawer", "move_slider_right", "turn_off_led", "turn_on_lightbulb", "unstack_block",
                "place_in_slider", "lift_red_block_drawer", "push_into_drawer"} & set(valid)
    base.set_drawer(DRAWER_TRAVEL)
    base.set_slider(SLIDER_TRAVEL)
    valid = valid_subtasks(base.snapshot())
    assert {"close_drawer", "move_slider_right", "lift_red_block_table"} <= set(valid)
    assert ("push_into_drawer" in valid) == any(b.in_drawer_lane for b in base.snapshot().blocks.values())
    _put(base, "blue", _lane_spot(base, 0.12))
    assert "push_into_drawer" in valid_subtasks(base.snapshot())
    assert not {"open_drawer", "move_slider_left", "place_in_slider", "place_in_drawer"} & set(valid)
    # As in CALVIN, a held block must be put down before anything else.
    _hold(base, "red")
    assert valid_subtasks(base.snapshot()) == ["place_in_slider", "place_in_drawer", "stack_block"]


def _lane_spot(base: PlayTableEnv, from_edge: float, dy: float = 0.0) -> np.ndarray:
    return np.array([DESK_X[0] + from_edge, base.layout.drawer_y + dy, 0.0])


def test_a_block_is_in_the_drawers_lane_only_in_front_of_it_with_a_free_way_to_the_edge(envs):
    """`in_drawer_lane`: on the desk in front of the drawer, near enough the edge, nothing between it and the edge
    or where the fingers come down behind it; push_into_drawer needs such a block and an open, empty drawer."""
    env, _ = envs("A")
    base = env.unwrapped
    env.reset(seed=3, options={"subtask": "turn_on_led"})
    base.set_drawer(DRAWER_TRAVEL)
    _put(base, "red", np.array([-0.15, -0.3, 0.0]))
    _put(base, "pink", np.array([-0.15, 0.0, 0.0]))
    for spot, expected in ((_lane_spot(base, 0.10), True), (_lane_spot(base, 0.24, dy=0.03), True),
                           (_lane_spot(base, 0.10, dy=0.06), False), (_lane_spot(base, 0.30), False)):
        _put(base, "blue", spot)
        assert base.in_drawer_lane("blue") is expected, spot
        assert ("push_into_drawer" in valid_subtasks(base.snapshot())) is expected, spot
    _put(base, "blue", _lane_spot(base, 0.20))
    _put(base, "pink", _lane_spot(base, 0.08, dy=0.02))  # in the way to the edge: pink is the one to push
    assert not base.in_drawer_lane("blue") and base.in_drawer_lane("pink")
    _put(base, "pink", _lane_spot(base, 0.27))  # where the fingers come down behind blue
    assert not base.in_drawer_lane("blue")
    _put(base, "pink", np.array([-0.15, 0.0, 0.0]))
    base.set_drawer(0.0)
    assert base.in_drawer_lane("blue") and "push_into_drawer" not in valid_subtasks(base.snapshot())


def test_a_block_off_the_desk_rests_on_nothing(envs):
    """A block fallen beside the desk (or onto the floor) is not on the table."""
    env, _ = envs("A")
    base = env.unwrapped
    env.reset(seed=3, options={"subtask": "turn_on_led"})
    base.set_drawer(0.0)
    _put(base, "blue", np.array([DESK_X[0] - 0.08, -0.4, 0.0]))
    assert base.snapshot().blocks["blue"].support is None


def test_button_press_toggles_the_led_once(envs):
    """One press of the button turns the LED on, the next one off."""
    env, executor = envs("C")
    env.reset(seed=4, options={"subtask": "turn_on_led"})
    base = env.unwrapped
    assert not base.led_on
    assert run_expert(env, executor).success and base.led_on
    base.set_subtask("turn_off_led")
    assert run_expert(env, executor).success and not base.led_on


# ----------------------------------------------------------------------------- experts
@pytest.mark.parametrize("name", sorted(EXPERTS))
def test_expert_succeeds(name, envs):
    """Every scripted expert solves its subtask (one seed, the experts spread over the four variants).

    A subtask a reset cannot start (placing a held block, lifting one from the drawer or the shelf,
    unstacking) is first set up by the experts of the shortest chain that leads to it."""
    variant = "ABCD"[sorted(EXPERTS).index(name) % 4]  # spread the experts over the four layouts
    env, executor = envs(variant)
    setup = prepare_subtask(env, executor, name, 100)
    assert setup is not None, f"could not set up {name}"
    assert setup or env.unwrapped.subtask_valid()
    run = run_expert(env, executor, mid_episode=bool(setup))
    assert run.success, f"{name} on {variant}: {run.failure}"
    assert 1 <= len(run.keyposes) <= env.unwrapped.max_keyposes


def test_state_dict_round_trips_the_lights(envs):
    """The LED, the bulb and the button latch live outside the physics; the env state carries them."""
    env, _ = envs("C")
    base = env.unwrapped
    env.reset(seed=4)
    base.set_led(True)
    base.set_switch(SWITCH_TRAVEL)
    state = base.get_state_dict()
    drawer = base.drawer_q
    env.reset(seed=5)
    base.set_led(False)
    base.set_switch(0.0)
    base.set_state_dict(state)
    assert base.led_on and base.bulb_on and abs(base.drawer_q - drawer) < 1e-6
    state["calvin_lights"][0, 0] = 0.0
    base.set_state_dict(state)
    assert not base.led_on and base.bulb_on


# ----------------------------------------------------------------------------- named objects (the taxonomy's)
@pytest.mark.parametrize("name, referent, distractors", [
    ("lift_red_block_table", "red block", {"blue block", "pink block"}),
    ("open_drawer", "drawer knob", {"door knob", "button", "switch"}),
    ("turn_on_lightbulb", "switch", {"drawer knob", "door knob", "button"}),
    ("place_in_drawer", "drawer tray", {"shelf"}),
    ("stack_block", None, set()),
])
def test_the_desk_declares_what_each_subtask_names_and_the_expert_goes_there(name, referent, distractors, envs):
    from maniskill_dda.evaluation.taxonomy import measure_prediction

    env, executor = envs("B")
    setup = prepare_subtask(env, executor, name, 7)
    assert setup is not None
    base = env.unwrapped
    objects = base.declare_objects()
    assert len(objects) == 9 and all(np.isfinite(o.points).all() for o in objects.values())
    assert base.referent() == referent
    assert {n for n, o in objects.items() if o.role == "distractor"} == distractors
    if referent is None:
        return
    # the expert's keyposes end at the referent: the nearest named object of its closest one is the referent
    tcp = np.concatenate(base.pose_of(base.agent.tcp))
    # as the evaluator does: an open hand holds nothing (contacts read just after a reset are stale)
    held = None if base.gripper_openness() > 0.9 else base.grasped(objects)
    measured = [measure_prediction(objects, kp.pose7(), tcp, held) for kp in base.expert_keyposes()]
    closest = min(measured, key=lambda m: m["referent_distance"])
    assert closest["nearest_object"] == referent and closest["referent_distance"] < 0.03, measured
    if name.startswith("lift"):
        assert run_expert(env, executor, mid_episode=bool(setup)).success
        assert base.grasped()[0] == referent
