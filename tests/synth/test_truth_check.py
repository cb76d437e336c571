"""The interaction truth checks itself: each check fires on the fault it names, the writer refuses an invalid
truth, the planner keeps free frames clear, and an invalid truth is re-planned (``hmdo synth check`` on a
written session: tests/synth/test_sequence.py)."""

import numpy as np
import pytest

from hmdo_geom.hand.model import HandModel
from hmdo_geom.synth.contact_truth import HandDistance
from hmdo_geom.synth.dolls import make_doll
from hmdo_geom.synth.sequence import (
    FREE_CLEARANCE,
    ContactOptions,
    TruthInvalid,
    plan_motion,
    simulate_truth,
)
from hmdo_geom.synth.truth_check import TruthLimits, check_truth_frame


@pytest.fixture(scope="module")
def hand() -> HandModel:
    return HandModel.build("right")


def _checks(problems):
    return sorted(p.split(":")[0] for p in problems)


def test_each_check_fires_on_its_fault(uv_sphere):
    ball = uv_sphere(0.05, [0.0, 0.0, 0.06])
    far_box = uv_sphere(0.01, [0.0, 0.0, 0.2])  # the "hand", 8 cm above the ball
    V0 = ball.vertices
    ok = check_truth_frame(ball, V0, far_box.vertices, far_box.faces, frame=0, free=True)
    assert ok.ok and ok.max_displacement_mm == 0.0 and ok.hand_gap_mm == pytest.approx(80.0, abs=0.1)
    # moved by 2 mm with nothing touching: untouched (and free, as planned free of contact)
    moved = V0 + [0.0, 0.002, 0.0]
    c = check_truth_frame(ball, moved, far_box.vertices, far_box.faces, frame=3, free=True)
    assert _checks(c.problems) == ["free", "untouched"]
    # one pole pulled out by 3 cm: stretch beyond 1.6x
    pulled = V0.copy()
    top = int(np.argmax(V0[:, 2]))
    pulled[top, 2] += 0.03
    c = check_truth_frame(ball, pulled, far_box.vertices, far_box.faces, frame=1, free=False)
    assert "stretch" in _checks(c.problems) and c.max_edge_stretch > 1.6
    # a vertex slid over its neighbours folds faces
    folded = V0.copy()
    folded[top, 0] += 0.012  # the pole slid 12 mm sideways past its ring of neighbours: half its fan turns over
    c = check_truth_frame(ball, folded, far_box.vertices, far_box.faces, frame=1, free=False)
    assert "folded" in _checks(c.problems)
    # a hand sunk 5 mm into the ball: penetration both ways; the doll at rest but touched is not "untouched"
    sunk = uv_sphere(0.01, [0.0, 0.0, 0.06 + 0.05 + 0.005])
    c = check_truth_frame(ball, V0, sunk.vertices, sunk.faces, frame=2, free=False)
    assert _checks(c.problems) == ["penetration"]
    assert c.max_hand_penetration_mm == pytest.approx(5.0, abs=0.6)
    # the solver's own verdict is reported
    c = check_truth_frame(ball, V0, far_box.vertices, far_box.faces, frame=0, free=False, converged=False)
    assert _checks(c.problems) == ["converged"]
    with pytest.raises(ValueError, match="max_edge_stretch"):
        TruthLimits(max_edge_stretch=1.0)


@pytest.fixture(scope="module")
def rabbit_pinch(hand):
    # the pinch the issue found tearing the rabbit (seed 4): its ears stand where the hand used to come down
    doll = make_doll("rabbit", seed=4, target_vertices=6000)
    return doll, plan_motion(hand, doll, "pinch", n_frames=5, seed=4)


def test_planner_keeps_the_whole_hand_clear_in_free_frames(hand, rabbit_pinch):
    doll, motion = rabbit_pinch
    assert motion.free.tolist() == [True, True, False, False, True]
    dist = HandDistance(doll.vertices, doll.faces)
    free = np.flatnonzero(motion.free)
    for k in free:
        H = (hand.skin(motion.theta[k]) - motion.object_t[k]) @ motion.object_R[k]
        assert dist.query(H)[0].min() >= FREE_CLEARANCE - 1e-9, k
    # and along the way between consecutive free frames (the simulator's sub-steps)
    for a, b in zip(free[:-1], free[1:], strict=True):
        if b != a + 1:
            continue
        Ha, Hb = (hand.skin(motion.theta[a]) for a in (a, b))
        for w in np.linspace(0.0, 1.0, 9):
            assert dist.query((1 - w) * Ha + w * Hb)[0].min() > 0.0


def test_simulate_truth_refuses_what_it_cannot_make_valid(hand, rabbit_pinch):
    doll, motion = rabbit_pinch
    res, checks = simulate_truth(doll, hand, motion, ContactOptions())
    assert all(c.ok for c in checks)
    pressed = [c for c in checks if not c.free]
    assert max(c.max_displacement_mm for c in pressed) > 3.0  # the pinch does dent the doll
    assert all(c.max_displacement_mm == 0.0 for c in checks if c.free)
    # a bound no dent can meet: every re-solve fails and the error names the frame and the check. Coarse
    # sub-steps (8 mm, not 1.5): any dent stretches an edge past 1.001×, so the refusal does not depend on them,
    # and the three solves of the first pressed frame (1×, ½×, ¼× the step) cost a quarter as much
    coarse = ContactOptions(max_step=0.008, contact_band=0.008)
    with pytest.raises(TruthInvalid, match=r"^frame \d+: stretch: "):
        simulate_truth(doll, hand, motion, coarse, limits=TruthLimits(max_edge_stretch=1.001))


def _planner_stand_in(motion, calls):
    """A stand-in for :func:`plan_motion` (not under test here): ``motion`` relabelled with the layout asked
    for; records ``(first_layout, press_depth)`` of every call."""
    from dataclasses import replace

    def plan(model, doll, form, *, n_frames, fps, options, seed, first_layout=0):
        calls.append((first_layout, options.press_depth))
        return replace(motion, layout=first_layout)

    return plan


def test_an_invalid_truth_is_re_planned_with_the_next_layout(hand, rabbit_pinch, monkeypatch):
    """The re-planning loop of ``plan_and_simulate``. The simulator is a stand-in that fails on cue (the truth's
    own validity is the test above); the planner is real where the test asserts on its plans (the next layout's
    contacts lie elsewhere) and a stand-in where it only counts what it was asked for."""
    from hmdo_geom.synth import sequence as seq

    doll, planned0 = rabbit_pinch  # layout 0 of the stiff preset: the plan the loop makes first
    o = seq.sequence_options("stiff", form="pinch", n_frames=5)
    real_plan = seq.plan_motion
    plans = {}

    def known_first_layout(model, doll_, form, *, first_layout=0, options=None, **kw):  # planned once, reused
        if first_layout == 0 and options == o.motion:
            return planned0
        plans[first_layout] = real_plan(model, doll_, form, first_layout=first_layout, options=options, **kw)
        return plans[first_layout]

    tried, simulated = [], (["results"], ["checks"])

    def first_layout_tears(doll_, model, motion, *args, **kw):  # a stand-in for a truth that folds in layout 0
        tried.append(motion.layout)
        if motion.layout == 0:
            raise TruthInvalid("frame 2: folded: 3 faces turned by more than 90°")
        return simulated

    monkeypatch.setattr(seq, "plan_motion", known_first_layout)
    monkeypatch.setattr(seq, "simulate_truth", first_layout_tears)
    motion, results, checks, planned = seq.plan_and_simulate(hand, doll, o, seed=4)
    assert tried == [0, 1] and motion.layout == 1 and planned == o.motion
    assert (results, checks) == simulated and motion is plans[1]  # the re-planned motion's own truth
    # the second layout's contacts are elsewhere: its hand differs from the first layout's in the press frames
    assert np.abs(motion.theta[2] - planned0.theta[2]).max() > 1e-3

    calls, sims = [], []

    def deep_press_overstretches(doll_, model, motion, *args, **kw):  # stretch at the full depth only
        sims.append(motion.layout)
        if len(sims) == 1:
            raise TruthInvalid("frame 2: stretch: an edge at 1.61× its rest length (limit 1.60×)")
        return simulated

    monkeypatch.setattr(seq, "plan_motion", _planner_stand_in(planned0, calls))
    monkeypatch.setattr(seq, "simulate_truth", deep_press_overstretches)
    motion, _, _, planned = seq.plan_and_simulate(hand, doll, o, seed=4)
    depth = o.motion.press_depth
    assert calls == [(0, depth), (0, pytest.approx(depth * seq.SHALLOWER))] and sims == [0, 0]
    assert motion.layout == 0 and planned.press_depth == pytest.approx(depth * seq.SHALLOWER)

    def always_tears(doll_, model, motion, *args, **kw):
        raise TruthInvalid(f"frame 2: folded: layout {motion.layout}")

    calls.clear()
    monkeypatch.setattr(seq, "simulate_truth", always_tears)
    with pytest.raises(TruthInvalid, match=r"^frame 2: folded: layout 0 \(and in the 3 re-planned motions\)$"):
        seq.plan_and_simulate(hand, doll, o, seed=4)
    assert calls == [(k, depth) for k in range(seq.n_layouts("pinch"))]
