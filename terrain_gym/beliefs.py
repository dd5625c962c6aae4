"""The belief interface: how terrain beliefs enter the simulator's environments.

A belief source turns each new audio clip into a probability vector over the nine classes
(non-negative, summing to one). ``terrain_gym`` only knows this protocol; ``classifiers``
implements it (``classifiers.streaming.StreamingClassifier``), and any callable with the same
shape works, so environments never import a classifier.
"""

from __future__ import annotations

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

    classes: tuple[str, ...]

    def reset(self) -> None: ...

    def __call__(self, clip: np.ndarray) -> np.ndarray: ...


BELIEF_SUM_TOLERANCE = 1e-2
"""How far from 1 a belief's sum may be: a bfloat16 softmax over nine classes is off by up to
0.003 (float16: 0.0004, float32: 1e-7; measured over 5,000 random vectors), while unnormalised
scores or logits are off by far more."""


def check_belief(belief: np.ndarray, classes: tuple[str, ...] = TERRAIN_NAMES) -> np.ndarray:
    """Return ``belief`` as float64 after checking it is a probability vector over ``classes``.

    A sum within :data:`BELIEF_SUM_TOLERANCE` of 1 is accepted; one off by more than 1e-6 (a
    half-precision softmax) is renormalised, so float32 beliefs pass unchanged."""
    try:
        b = np.asarray(belief, dtype=np.float64)
    except (TypeError, ValueError, RuntimeError) as err:  # a dict, a tensor that requires grad, ...
        raise ValueError(f"a belief must be an array of {len(classes)} probabilities, got {type(belief).__name__} "
                         f"({err}); return a numpy array (from torch: compute under torch.no_grad(), then "
                         ".cpu().numpy())") from None
    if b.shape != (len(classes),):
        hint = " (a batch of one, as predict_proba gives: return belief[0])" if b.shape == (1, len(classes)) else ""
        raise ValueError(f"a belief must have shape ({len(classes)},), got {b.shape}{hint}")
    total = float(b.sum())
    if not np.all(np.isfinite(b)) or np.any(b < -1e-9) or abs(total - 1.0) > BELIEF_SUM_TOLERANCE:
        raise ValueError(f"a belief must be finite, non-negative and sum to 1 (within {BELIEF_SUM_TOLERANCE:g}), "
                         f"got {b} (sum {total:.6g}); apply a softmax to scores or logits")
    if abs(total - 1.0) > 1e-6:
        b = np.clip(b, 0.0, None) / total
    return b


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
