"""What a belief source of your own is told when it gets something wrong: the problem and the fix."""

from __future__ import annotations

import re

import numpy as np
import pytest

from terrain_gym.courses import Segment
from terrain_gym.envs.speed_adapt import SpeedAdaptEnv
from terrain_gym.terrains import TERRAIN_NAMES

SHORT = [Segment("asphalt", 1.5), Segment("cobble", 1.5)]


def _source(classes=TERRAIN_NAMES, give=lambda clip: np.full(9, 1 / 9)):
    return type("Mine", (), {"classes": classes, "reset": lambda self: None,
                             "__call__": lambda self, clip: give(clip)})()


def test_float32_complement_a_hair_below_zero_is_clipped_not_refused():
    from terrain_gym.beliefs import check_belief

    p = np.zeros(9, np.float32)
    p[:8] = np.float32(1 / 8)
    p[0] += np.float32(1.2e-7)
    p[8] = np.float32(1) - p[:8].sum(dtype=np.float32)  # float32 rounding: -1.19e-07
    assert p[8] < 0
    b = check_belief(p)
    assert b.min() == 0.0 and b.sum() == pytest.approx(1.0, abs=1e-12)


def test_negative_belief_names_the_class_not_a_softmax_of_probabilities():
    from terrain_gym.beliefs import check_belief

    with pytest.raises(ValueError, match=r"must be non-negative, got .*: mowed_grass is -0\.2; "):
        check_belief(np.r_[1.2, -0.2, np.zeros(7)])
    with pytest.raises(ValueError, match=r"sum to 1 .*\(sum 36\); apply a softmax"):  # scores: as before
        check_belief(np.arange(9.0))


def test_dict_belief_says_how_to_make_the_array():
    from terrain_gym.beliefs import check_belief

    with pytest.raises(ValueError, match=r"got dict .*return np\.array\(\[belief\[name\] for name in classes\]\)"):
        check_belief(dict.fromkeys(TERRAIN_NAMES, 1 / 9))


def test_text_is_no_belief_though_numpy_reads_it_as_numbers():
    from terrain_gym.beliefs import check_belief

    u = 1 / len(TERRAIN_NAMES)
    for text, held in ((np.array(["0.1111"] * 9), r"a numpy array of dtype <U6"),
                       (np.array([b"0.1111"] * 9), r"a numpy array of dtype \|S6"),
                       (["0.1111"] * 9, "a list"), ((*[u] * 8, "0.1111"), "a tuple"), ([["0.1111"] * 9], "a list"),
                       (np.array([u] * 8 + ["0.1111"], dtype=object), "a numpy array of dtype object")):
        with pytest.raises(ValueError, match=rf"must be an array of 9 numbers, got {held} holding text \(the first: "
                                             r"b?'0\.1111'\); a belief is the probabilities, not their text: return "
                                             r"them as numbers \(.*float\(s\)"):
            check_belief(text)
    # Numbers stay taken in every form they were: half, single and double floats, a one-hot of ints or
    # bools, lists, tuples, numpy scalars and object arrays of numbers.
    for numbers in (np.full(9, u, np.float16), np.full(9, u, np.float32), np.full(9, u), np.eye(9, dtype=int)[3],
                    np.eye(9, dtype=bool)[3], [u] * 9, (u,) * 9, [np.float32(u)] * 9, np.array([u] * 9, dtype=object)):
        b = check_belief(numbers)
        assert b.dtype == np.float64 and b.shape == (9,) and b.sum() == pytest.approx(1.0)
    env = SpeedAdaptEnv(course=SHORT, belief_source=_source(give=lambda clip: np.array(["0.1111"] * 9)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"returned a bad belief: a belief must be an array of 9 numbers, got a numpy "
                                         r"array of dtype <U6 holding text .*; call reset\(\) before the next step$"):
        env.step(np.zeros(1, np.float32))
    env.close()


def test_classes_in_another_order_or_other_names_say_what_to_do():
    with pytest.raises(ValueError, match=r"the same names in another order: .*yours\.index\(name\)"):
        SpeedAdaptEnv(course=SHORT, belief_source=_source(tuple(reversed(TERRAIN_NAMES))))
    renamed = ("asphalt", "grass", *TERRAIN_NAMES[2:])
    with pytest.raises(ValueError, match=r"\(missing 'mowed_grass'; unknown 'grass'\); .*map your model's classes"):
        SpeedAdaptEnv(course=SHORT, belief_source=_source(renamed))
    with pytest.raises(ValueError, match=r"\(missing 'carpet'\)"):
        SpeedAdaptEnv(course=SHORT, belief_source=_source(TERRAIN_NAMES[:8]))


def test_error_names_a_multiline_repr_source_on_one_line():
    class Big:
        classes = TERRAIN_NAMES

        def __repr__(self):
            return "Big(\n" + "  (layer): Linear()\n" * 30 + ")"

        def reset(self):
            pass

        def __call__(self, clip):
            return np.ones(9)

    env = SpeedAdaptEnv(course=SHORT, belief_source=Big())
    env.reset(seed=0)
    with pytest.raises(ValueError) as err:
        env.step(np.zeros(1, np.float32))
    assert "\n" not in str(err.value) and re.search(r"belief_source <.*Big object> returned a bad belief", str(err.value))
    env.close()


def test_missing_sound_file_is_named_as_missing(tmp_path):
    from terrain_gym.audio.wavio import read_audio

    with pytest.raises(ValueError, match="nope.wav: no such file; check the path"):
        read_audio(tmp_path / "nope.wav")


def test_streaming_classifier_given_a_batch_points_to_batch_beliefs():
    from classifiers.belief_source import load_belief_source

    source = load_belief_source("clean")
    with pytest.raises(ValueError, match=r"got \(3, 8820\): the streaming classifier takes one clip a call.*batch_beliefs"):
        source(np.zeros((3, 8820), np.float32))
    with pytest.raises(ValueError, match=r"got \(144000,\): a recording at 44\.1 kHz is cut .*which resamples it"):
        source(np.zeros(144000, np.float32))


def test_streaming_classifier_warns_of_a_silent_clip_as_batch_beliefs_does():
    from classifiers.belief_source import load_belief_source

    source = load_belief_source("clean")
    with pytest.warns(UserWarning, match="digitally silent clip"):
        source(np.zeros(8820, np.float32))
    loud = np.random.default_rng(0).normal(0, 0.1, 8820).astype(np.float32)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        source(loud)  # no warning for audio


def test_classes_that_are_not_names_are_refused_with_a_value_error():
    # [["asphalt"], ...]: the hint's set() raised "TypeError: unhashable type: 'list'"
    with pytest.raises(ValueError, match=r"give the class names as strings"):
        SpeedAdaptEnv(course=SHORT, belief_source=_source([[name] for name in TERRAIN_NAMES]))


@pytest.mark.parametrize("spec", ["", " "])
def test_an_empty_belief_source_name_is_named_as_empty_not_as_a_folder(spec):
    # Path("") is ".", so belief_source="" (an unset variable, --env-kwargs '{"belief_source": ""}')
    # was refused as "classifier checkpoint '.' is a folder".
    with pytest.raises(ValueError, match=r"classifier '\s*' is empty; use 'clean'"):
        SpeedAdaptEnv(course=SHORT, belief_source=spec)
