"""RLB-PushButtons-v2 (RLBench's 50 variations) and RLB-PushButtons-v1 (every colour sequence): push
coloured buttons in the named order.

The success condition follows RLBench's own task (stepjam/RLBench, `rlbench/tasks/push_buttons.py`
with `rlbench/backend/conditions.py`): a button counts as pressed when its prismatic joint is more
than 0.003 m from where it started (`JointCondition(target_button_joint<i>, 0.003)`, an absolute
3 mm, whatever the travel), and the sequence is one `ConditionSet(..., order_matters=True,
simultaneously_met=False)`: the next button of the sequence is counted as soon as it is down past
3 mm, the ones after it are looked at only once it has been counted, and presses of buttons that
are not next (a distractor, a later one pressed early) are ignored rather than failing the
episode. RLBench asks for the success at every simulation step along a planned path
(`EndEffectorPoseViaPlanning.action`); `_track_state` runs at every control step here.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Iterator

import numpy as np
import sapien
from maniskill_dda.tasks.common.builders import build_push_button, sample_separated_xy, set_color
from maniskill_dda.tasks.common.named_objects import NamedObject, choices
from maniskill_dda.tasks.common.palette import COLOR_NAMES, PALETTE, rgba
from maniskill_dda.tasks.common.panda_env import REST_DOWN
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose

# gymnasium calls v1 "out of date" whenever it is made, since a v2 is registered; v1 is a variant of the scene that
# asks other variations, not an older version of v2.
warnings.filterwarnings("ignore", message=r".*The environment RLB-PushButtons-v1 is out of date",
                        category=DeprecationWarning)

NUM_BUTTONS = 3
NUM_COLORS = len(PALETTE)
MAX_SEQUENCE = 3

HOUSING_HALF = (0.035, 0.035, 0.0125)
HOUSING_COLOR = [0.25, 0.25, 0.27, 1.0]
CAP_RADIUS = 0.02
CAP_HALF_LENGTH = 0.012
# The cap's centre at rest: it sinks 4 mm into the housing so it never looks detached.
CAP_REST_Z = 2 * HOUSING_HALF[2] + CAP_HALF_LENGTH - 0.004
TRAVEL = 0.015
# RLBench's JointCondition threshold: 3 mm of joint travel from the start, in metres (20% of our travel).
PRESS_THRESHOLD = 0.003
PRESS_DEPTH = 0.015  # cap depth the expert aims for: the stop, since the arm lags 1-3 mm under the spring
FINGERTIP_BELOW_TCP = 0.0085  # the closed Panda fingertips reach this far below the TCP
SPRING_STIFFNESS = 500.0
SPRING_DAMPING = 5.0
HOVER = 0.05  # TCP height above the cap top before and after a press
PRESS_QUAT = REST_DOWN


def _count(length: int) -> int:
    """Number of ordered sequences of `length` distinct palette colours."""
    n = 1
    for k in range(length):
        n *= NUM_COLORS - k
    return n


def sequence_of(variation: int) -> tuple[int, ...]:
    """The ordered palette indices of a variation.

    Variations enumerate every sequence of 1, 2, then 3 distinct colours, each length in
    `itertools.permutations(range(20), length)` order (lexicographic), decoded in mixed radix.
    """
    rank = int(variation)
    for length in range(1, MAX_SEQUENCE + 1):
        n = _count(length)
        if rank < n:
            remaining = list(range(NUM_COLORS))
            seq = []
            for k in range(length):
                # Sequences sharing their first k+1 colours form a block of this many entries.
                block = 1
                for j in range(k + 1, length):
                    block *= NUM_COLORS - j
                seq.append(remaining.pop(rank // block))
                rank %= block
            return tuple(seq)
        rank -= n
    total = sum(_count(k) for k in range(1, MAX_SEQUENCE + 1))
    raise ValueError(f"variation {variation} out of range [0, {total - 1}]")


def build_button(scene, name: str):
    """One of the task's buttons (cap colour set per episode)."""
    return build_push_button(scene, name, HOUSING_HALF, HOUSING_COLOR, CAP_RADIUS, CAP_HALF_LENGTH, rgba(0),
                             CAP_REST_Z, TRAVEL, initial_pose=sapien.Pose(p=[0.3, 0, 0]))


@register_task("RLB-PushButtons-v1")
class PushButtonsEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    Three push buttons with coloured caps stand on the table. The robot must press the buttons
    of the named colours one after the other, in the named order (one, two or three of them),
    and no other button.

    This is the extended variant, a harder test of following colour words than the benchmark: every
    ordered sequence of 1-3 colours can be asked for, so most episodes need three presses and any colour
    can come first. The suites evaluate RLBench's own 50 variations, `RLB-PushButtons-v2`.

    **Randomizations:**
    - the variation (an ordered sequence of 1-3 distinct colours of the 20-colour palette; 7240 in all,
      in `sequence_of` order) and the instruction paraphrase, from the episode seed
    - the colours of the buttons not in the sequence (distinct, from the rest of the palette)
    - which button carries which colour
    - the button positions, x in [-0.12, 0.12] m and y in [-0.25, 0.25] m, at least 0.12 m apart

    **Success Conditions:**
    - every button of the colour sequence was pressed (cap pushed down more than 3 mm of its 1.5 cm
      travel, RLBench's JointCondition threshold), each one after the one before it in the sequence
      had been counted (RLBench's ordered ConditionSet); presses of other buttons, or of a sequence
      button before its turn, are ignored (they neither count nor fail the episode)
    """

    num_variations = sum(_count(k) for k in range(1, MAX_SEQUENCE + 1))
    benchmark_variations = 50  # RLBench's own: RLB-PushButtons-v2
    #: palette indices the buttons outside the sequence draw their colours from
    spare_colors: tuple[int, ...] = tuple(range(NUM_COLORS))
    #: the paraphrases: (the first colour's phrase, each later colour's phrase)
    templates: tuple[tuple[str, str], ...] = (
        ("push the {} button", ", then the {} button"),
        ("press the {} button", ", then press the {} button"),
        ("push down the {} button", ", then push down the {} one"),
    )

    @classmethod
    def color_sequence(cls, variation: int) -> tuple[int, ...]:
        """The ordered palette indices of the buttons that `variation` names."""
        return sequence_of(variation)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        first, *rest = [COLOR_NAMES[c] for c in cls.color_sequence(variation)]
        return [head.format(first) + "".join(then.format(c) for c in rest) for head, then in cls.templates]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return "-".join(COLOR_NAMES[c] for c in cls.color_sequence(variation))

    def _load_objects(self, options: dict) -> None:
        self.buttons = [build_button(self.scene, f"button{i}") for i in range(NUM_BUTTONS)]
        self.caps = [b.links_map[f"button{i}_cap"] for i, b in enumerate(self.buttons)]
        self.press_history: list[int] = []
        self.target_buttons: list[int] = []
        self.pressed_in_order = 0

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        xy = sample_separated_xy(rng, NUM_BUTTONS, [-0.12, -0.25], [0.12, 0.25], 0.12)
        seq = list(self.color_sequence(self.variation))
        others = [c for c in self.spare_colors if c not in seq]
        colors = seq + [int(c) for c in rng.choice(others, NUM_BUTTONS - len(seq), replace=False)]
        order = rng.permutation(NUM_BUTTONS)  # colour k goes on button order[k]
        self.button_colors = [0] * NUM_BUTTONS
        for k, b in enumerate(order):
            self.button_colors[int(b)] = colors[k]
        self.target_buttons = [int(order[k]) for k in range(len(seq))]
        self.press_history = []
        self.pressed_in_order = 0
        for i, button in enumerate(self.buttons):
            button.set_pose(sapien.Pose(p=[xy[i, 0], xy[i, 1], 0.0]))
            button.set_qpos(np.zeros(1, dtype=np.float32)[None])
            button.set_qvel(np.zeros(1, dtype=np.float32)[None])
            joint = button.active_joints[0]
            joint.set_drive_properties(SPRING_STIFFNESS, SPRING_DAMPING)
            joint.set_drive_target(np.zeros(1, dtype=np.float32)[None])
            set_color(self.caps[i], rgba(self.button_colors[i]))

    def button_depth(self, i: int) -> float:
        """How far the cap of button `i` is pushed down (metres, 0 at rest)."""
        return -float(self.buttons[i].get_qpos()[0, 0].item())

    def _track_state(self) -> None:
        # Kept at every step: a button pushed and let go within one move counts.
        # `press_history` records the order of first presses of any button (for inspection);
        # `pressed_in_order` is RLBench's ordered ConditionSet index, which the success test reads.
        for i in range(NUM_BUTTONS):
            if i not in self.press_history and self.button_depth(i) > PRESS_THRESHOLD:
                self.press_history.append(i)
        while (self.pressed_in_order < len(self.target_buttons)
               and self.button_depth(self.target_buttons[self.pressed_in_order]) > PRESS_THRESHOLD):
            self.pressed_in_order += 1

    def _success(self) -> bool:
        return self.pressed_in_order == len(self.target_buttons)

    def cap_top(self, i: int) -> np.ndarray:
        """World position of the centre of the top face of button `i`'s cap."""
        pos, _ = self.pose_of(self.caps[i])
        return pos + np.array([0.0, 0.0, CAP_HALF_LENGTH])

    def declare_objects(self) -> dict[str, NamedObject]:
        """The three buttons by colour (their cap tops). The referent is the next button of the sequence, the
        first one not yet counted (`pressed_in_order`; None once all are); the buttons counted before it are
        done with (going back to one is no mistake), the others are distractors."""
        names = [f"{COLOR_NAMES[c]} button" for c in self.button_colors]
        done = self.pressed_in_order
        referent = names[self.target_buttons[done]] if done < len(self.target_buttons) else None
        objects = choices({name: self.cap_top(i) for i, name in enumerate(names)}, referent)
        for i in self.target_buttons[:done]:
            objects[names[i]] = NamedObject(objects[names[i]].points)
        return objects

    def expert_keyposes(self) -> Iterator[Keypose]:
        for b in self.target_buttons:
            top = self.cap_top(b)
            up = top + np.array([0.0, 0.0, HOVER])
            yield Keypose(up, PRESS_QUAT, False)  # the first one also closes the gripper
            yield Keypose(top - np.array([0.0, 0.0, PRESS_DEPTH - FINGERTIP_BELOW_TCP]), PRESS_QUAT, False)
            yield Keypose(up, PRESS_QUAT, False)



#: RLBench's push_buttons colour list: the palette without red and lime (its buttons turn red and green).
RLBENCH_COLORS: tuple[int, ...] = tuple(i for i, name in enumerate(COLOR_NAMES) if name not in ("red", "lime"))
RLBENCH_VARIATIONS = 50


def rlbench_sequence(variation: int) -> tuple[int, ...]:
    """The ordered palette indices that RLBench's push_buttons variation `variation` (0-49) names.

    RLBench (stepjam/RLBench, `rlbench/tasks/push_buttons.py`) takes colour permutation
    ``variation // 3`` of ``itertools.permutations(colors, 3)`` over its 18-colour list and asks for its
    first ``1 + variation % 3`` colours. So the first button is always maroon, the second green
    (blue in variation 49), and the third varies: 17 variations ask for one button, 17 for two, 16 for three.
    """
    if not 0 <= int(variation) < RLBENCH_VARIATIONS:
        raise ValueError(f"variation {variation} out of range [0, {RLBENCH_VARIATIONS - 1}]")
    perm = next(itertools.islice(itertools.permutations(RLBENCH_COLORS, 3), int(variation) // MAX_SEQUENCE, None))
    return tuple(perm[:1 + int(variation) % MAX_SEQUENCE])


@register_task("RLB-PushButtons-v2")
class PushButtonsRLBenchEnv(PushButtonsEnv):
    """
    **Task Description:**
    RLBench's push_buttons: three push buttons with coloured caps stand on the table, and the robot
    must press the buttons of the named colours one after the other, in the named order (one, two or
    three of them). The scene, the expert and the success test are those of `RLB-PushButtons-v1`; the
    variations and the instructions are RLBench's.

    **Randomizations:**
    - the variation, one of RLBench's 50 (:func:`rlbench_sequence`): "maroon", "maroon, green" or
      "maroon, green, X" for 16 third colours X (and "maroon, blue"), and the paraphrase (RLBench's
      three), from the episode seed
    - the colours of the buttons not in the sequence (distinct, from RLBench's 18 colours: the palette
      without red and lime)
    - which button carries which colour
    - the button positions, x in [-0.12, 0.12] m and y in [-0.25, 0.25] m, at least 0.12 m apart

    **Success Conditions:**
    - every button of the colour sequence was pressed (cap down more than 3 mm), each after the one
      before it had been counted; presses of other buttons are ignored (RLBench's ordered ConditionSet)
    """

    num_variations = RLBENCH_VARIATIONS
    benchmark_variations = None
    variant_of = "RLB-PushButtons-v1"
    spare_colors = RLBENCH_COLORS

    @classmethod
    def color_sequence(cls, variation: int) -> tuple[int, ...]:
        return rlbench_sequence(variation)

    templates = (  # RLBench's three
        ("push the {} button", ", then push the {} button"),
        ("press the {} button", ", then press the {} button"),
        ("push down the button with the {} base", ", then the {} one"),
    )


def wrong_outcome(env) -> None:
    """Press the sequence buttons in the wrong order (or a distractor for a one-colour sequence)."""
    base = env.unwrapped
    targets = list(base.target_buttons)
    if len(targets) == 1:
        wrong = [next(i for i in range(NUM_BUTTONS) if i not in targets)]
    else:
        wrong = targets[::-1]
    for i in wrong:
        base.buttons[i].set_qpos(np.full((1, 1), -TRAVEL, dtype=np.float32))
        base.buttons[i].set_qvel(np.zeros((1, 1), dtype=np.float32))
        base._track_state()  # record this press before the next one
        hold = np.append(base.agent.robot.get_qpos()[0, :7].cpu().numpy(), 1.0).astype(np.float32)
        for _ in range(3):
            env.step(hold)
