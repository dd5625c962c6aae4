"""The belief interface: how terrain beliefs enter the simulator's environments.

A belief source turns each new audio clip into a probability vector over the nine classes
(non-negative, summing to one). ``terrain_gym`` only knows this protocol; ``classifiers``
implements it (``classifiers.streaming.StreamingClassifier``), and any callable with the same
shape works, so environments never import a classifier.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Protocol, runtime_checkable

import numpy as np

from terrain_gym.terrains import TERRAIN_NAMES


@runtime_checkable
class BeliefSource(Protocol):
    """Streaming terrain beliefs from audio clips.

    ``classes`` names the classes of the returned vectors; ``reset()`` starts a new episode
    (forgets earlier clips); calling with one clip (float32 ``(n_samples,)`` at 44.1 kHz)
    returns probabilities of shape ``(len(classes),)`` that sum to 1 (a numpy array or anything
    ``numpy.asarray`` takes). An environment keeps the object it is given, so a source with
    state (earlier clips, an LSTM's) serves one environment: give each its own instance.
    """

    @property
    def classes(self) -> tuple[str, ...]: ...  # read only: a class attribute or a property

    def reset(self) -> None: ...

    def __call__(self, clip: np.ndarray) -> np.ndarray: ...


BELIEF_NEGATIVE_TOLERANCE = 1e-6
"""How far below zero a probability may be (and is clipped to 0): a float32 ``1 - sum(others)``
is off by up to about 5e-7; anything lower is a score, not a rounding."""

BELIEF_SUM_TOLERANCE = 1e-2
"""How far from 1 a belief's sum may be: a bfloat16 softmax over nine classes is off by up to
0.003 (float16: 0.0004, float32: 1e-7; measured over 5,000 random vectors), while unnormalised
scores or logits are off by far more."""


def class_differences(given: tuple[str, ...], expected: tuple[str, ...]) -> tuple[list[str], list[str]]:
    """The names of ``expected`` that ``given`` lacks, and those ``given`` has besides (both empty
    and the lengths equal: the same names, perhaps in another order)."""
    return [name for name in expected if name not in given], [name for name in given if name not in expected]


def check_belief(belief: np.ndarray, classes: tuple[str, ...] = TERRAIN_NAMES) -> np.ndarray:
    """Return ``belief`` as float64 after checking it is a probability vector over ``classes``.

    A sum within :data:`BELIEF_SUM_TOLERANCE` of 1 is accepted; one off by more than 1e-6 (a
    half-precision softmax) is renormalised, so float32 beliefs pass unchanged."""
    if isinstance(belief, dict):
        raise ValueError(f"a belief must be an array of {len(classes)} probabilities, got dict {belief!r:.60}; "
                         f"return np.array([belief[name] for name in classes]) with classes {classes}")
    if belief is None or isinstance(belief, (int, float, complex, str, bytes, set)):
        raise ValueError(f"a belief must be an array of {len(classes)} probabilities, got {type(belief).__name__} "
                         f"{belief!r:.60}" + ("; does the source's __call__ return its belief?" if belief is None else ""))
    if (text := _first_text(belief)) is not None:  # numpy reads "0.1111" as 0.1111, b"0.1" too
        held = f"a numpy array of dtype {belief.dtype}" if isinstance(belief, np.ndarray) else f"a {type(belief).__name__}"
        raise ValueError(f"a belief must be an array of {len(classes)} numbers, got {held} holding text "
                         f"(the first: {text!r:.40}); a belief is the probabilities, not their text: return them "
                         "as numbers (text read from a file or a reply: np.array([float(s) for s in texts]))")
    complex_array = isinstance(belief, np.ndarray) and np.iscomplexobj(belief)
    if complex_array or isinstance(belief, np.ma.MaskedArray):  # numpy would drop the imaginary part, the mask
        raise ValueError(f"a belief must be a plain real array of {len(classes)} probabilities, got "
                         f"{'a complex' if complex_array else 'a masked'} array; return its real "
                         "probabilities (np.asarray(..., dtype=float))")
    try:
        b = np.asarray(belief, dtype=np.float64)
    except (TypeError, ValueError, RuntimeError) as err:  # a tensor that requires grad, a bfloat16 one, ...
        raise ValueError(f"a belief must be an array of {len(classes)} probabilities, got {type(belief).__name__} "
                         f"({err}); return a numpy array (from torch: compute under torch.no_grad(), then "
                         ".float().cpu().numpy(), which also reads bfloat16)") from None
    if b.shape != (len(classes),):
        hint = " (a batch of one, as predict_proba gives: return belief[0])" if b.shape == (1, len(classes)) else ""
        raise ValueError(f"a belief must have shape ({len(classes)},), got {b.shape}{hint}")
    total = float(b.sum())  # NaN or inf in it if any entry is (this runs every step: few numpy calls)
    if not math.isfinite(total):
        raise ValueError(f"a belief must be finite, got {_one_line(b)}: the classifier produced NaN or inf "
                         "(diverged weights, or a division by zero on a silent clip)")
    lowest = float(b.min())
    if lowest < -BELIEF_NEGATIVE_TOLERANCE and abs(total - 1.0) <= BELIEF_SUM_TOLERANCE:
        k = int(b.argmin())
        raise ValueError(f"a belief must be non-negative, got {_one_line(b)}: {classes[k]} is {lowest:.3g}; "
                         "probabilities from a softmax never are: apply one to scores or logits, or clip the "
                         "negative entries to 0 and renormalise")
    if lowest < -BELIEF_NEGATIVE_TOLERANCE or abs(total - 1.0) > BELIEF_SUM_TOLERANCE:
        raise ValueError(f"a belief must be non-negative and sum to 1 (within {BELIEF_SUM_TOLERANCE:g}), "
                         f"got {_one_line(b)} (sum {total:.6g}); apply a softmax to scores or logits")
    if abs(total - 1.0) > 1e-6 or lowest < 0.0:  # a half-precision softmax; rounding just below zero
        b = np.clip(b, 0.0, None)
        b /= b.sum()
    return b


def _first_text(belief: object) -> str | bytes | None:
    """The first string or bytes held in ``belief`` (an array, a list or a tuple, nested or not), or None."""
    items: Iterable[object]
    if isinstance(belief, np.ndarray):
        if belief.dtype.kind in "SU":
            return (str if belief.dtype.kind == "U" else bytes)(belief.flat[0]) if belief.size else None
        items = belief.flat if belief.dtype.kind == "O" else ()
    elif isinstance(belief, (list, tuple)):
        items = belief
    else:
        return belief if isinstance(belief, (str, bytes)) else None
    return next((t for t in map(_first_text, items) if t is not None), None)


def _one_line(b: np.ndarray) -> str:
    """``b`` for an error message, on one line (numpy wraps long arrays), 4 decimals."""
    return np.array2string(b, precision=4, max_line_width=10**6)


def belief_correct(belief: np.ndarray, truth: np.ndarray | int) -> np.ndarray:
    """Whether each belief (``(..., classes)``) puts the true class (``truth``, ``-1`` off
    course: never correct) strictly above every other. A tie is not correct: ``argmax`` would
    credit an uninformative (uniform) belief to the first class, asphalt."""
    b = np.asarray(belief, dtype=np.float64)
    t = np.asarray(truth)
    on = t >= 0
    k = np.where(on, t, 0)[..., None]  # off course: any class, masked out below
    mine = np.take_along_axis(b, k, axis=-1)[..., 0]
    others = np.where(np.arange(b.shape[-1]) == k, -np.inf, b).max(axis=-1)
    return on & (mine > others)
