"""Classifier checkpoints: one file with everything needed to use or resume a model.

A checkpoint holds the weights, the model and front-end configurations, the class names, the
dataset mean spectrum (in the front end's state), the training data's manifest id, the code
version and optional training state. It is written atomically and loaded with
``torch.load(weights_only=True)``; loading checks the format and refuses a file for other
classes or another sample rate, or a truncated one, saying what differs.
"""

from __future__ import annotations

import errno
import io
import os
import zipfile
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np
import torch

from classifiers.dcnn import DCNN, DCNNConfig
from classifiers.frontend import FrontEnd, FrontEndConfig
from classifiers.shipped import resolve_checkpoint
from terrain_gym import __version__
from terrain_gym.beliefs import class_differences
from terrain_gym.fileio import write_bytes
from terrain_gym.terrains import TERRAIN_NAMES

FORMAT = "terrain-gym-dcnn/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used here; the message says what differs."""


class Loaded(NamedTuple):
    model: DCNN
    frontend: FrontEnd
    meta: dict[str, Any]


_BASE_CONVERSIONS: tuple[tuple[type, Callable[[Any], Any]], ...] = (
    (int, int.__int__), (float, float.__float__), (str, str.__str__))
"""Each base type's own conversion: a subclass's may be overridden (str() of a (str, Enum) member
is "Mode.CLEAN", not its value "clean")."""


def plain(value: Any, where: str = "extra") -> Any:
    """``value`` in the types a ``weights_only`` load reads back: paths become strings and numpy
    numbers Python numbers (either would make the saved file unreadable); dicts, lists, tuples,
    tensors, strings, numbers and None are kept. Anything else raises ``TypeError`` naming it."""
    if isinstance(value, np.generic):  # before float: np.float64 is a float subclass, but pickles as numpy
        return value.item()
    if value is None or isinstance(value, (bool, torch.Tensor)):
        return value
    for kind, convert in _BASE_CONVERSIONS:  # a subclass (torch.__version__, an IntEnum) pickles as itself
        if isinstance(value, kind):
            return convert(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value))
    if isinstance(value, dict):
        return {plain(k, where): plain(v, f"{where}[{k!r}]") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        items = [plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
        return items if isinstance(value, list) else tuple(items)
    raise TypeError(f"checkpoint {where}: a {type(value).__name__} cannot be stored; use numbers, strings, "
                    "lists, dicts or tensors")


MAX_N_FFT = 2**16
"""The largest front-end window a checkpoint may declare (1.5 s at 44.1 kHz): the window is built
from the configuration alone, so a 70 KB file declaring 2**32 allocated 16 GB."""


def _check_shapes(config: DCNNConfig, state: Any) -> None:
    """Raise ``ValueError`` unless ``state`` holds the weights of the model ``config`` describes,
    shape for shape, before that model is built: a 5 KB file whose configuration declares 15,000
    channels would have allocated gigabytes of weights only to refuse them."""
    with torch.device("meta"):  # shapes only: no memory, no initialisation
        expected = {k: tuple(v.shape) for k, v in DCNN(config).state_dict().items()}
    if not isinstance(state, dict):
        raise ValueError(f"model_state is {type(state).__name__}, not a state dict")
    given = {k: tuple(v.shape) for k, v in state.items() if isinstance(v, torch.Tensor)}
    wrong = sorted(k for k in expected.keys() | given.keys() if expected.get(k) != given.get(k))
    if wrong:
        k = wrong[0]
        raise ValueError(f"{len(wrong)} weights differ from the configuration's, first {k!r}: "
                         f"{given.get(k, 'missing')} where {expected.get(k, 'none')} is configured")


def _non_finite_weights(model: DCNN, frontend: FrontEnd) -> str | None:
    """What of the model's and front end's weights holds NaN or infinite values, if any."""
    for part, module in (("model", model), ("front-end", frontend)):
        for name, tensor in module.state_dict().items():
            if tensor.is_floating_point() and not torch.isfinite(tensor).all():
                return f"the {part} weights {name!r} hold NaN or infinite values"
    return None


def save_checkpoint(
    path: str | os.PathLike[str], model: DCNN, frontend: FrontEnd, *,
    classes: tuple[str, ...] = TERRAIN_NAMES, data_manifest_id: str = "", extra: dict[str, Any] | None = None,
) -> None:
    """Write a checkpoint atomically (``extra``: training state, metrics; see :func:`plain`).

    Refuses, before writing, arguments that would make a file that cannot be loaded or used:
    the model and front end swapped or of other types, class names that are not one string per
    model output, and ``extra`` values of other types.
    """
    if not isinstance(model, DCNN) or not isinstance(frontend, FrontEnd):
        raise TypeError(f"save_checkpoint(path, model, frontend) takes a DCNN and a FrontEnd, got "
                        f"{type(model).__name__} and {type(frontend).__name__}")
    if isinstance(classes, str) or not all(isinstance(c, str) for c in classes) or len(classes) != model.config.n_classes:
        raise ValueError(f"classes must be {model.config.n_classes} names, one per output of the model, "
                         f"got {classes!r}")
    model.config.check_input(frontend.config)
    bad = _non_finite_weights(model, frontend)
    if bad:  # loading would refuse the file
        raise ValueError(f"{bad} (a diverged training run?); not saved, so the file there stays as it was; "
                         "retrain, e.g. with a lower --lr or --clip-grad-norm")
    payload = {
        "format": FORMAT,
        "code_version": __version__,
        "classes": list(classes),
        "model_config": model.config.as_dict(),
        "frontend_config": frontend.config.as_dict(),
        "model_state": model.state_dict(),
        "frontend_state": frontend.state_dict(),
        "data_manifest_id": str(data_manifest_id),
        "extra": plain(extra or {}),
    }
    encoded = io.BytesIO()  # serialised in memory, written by Python: a full disk is then ENOSPC,
    torch.save(payload, encoded)  # not torch's "[enforce fail at inline_container.cc] unexpected pos"
    try:
        write_bytes(path, encoded.getbuffer(), suffix=".pt")
    except OSError as err:
        if err.errno == errno.ENOSPC:
            raise OSError(errno.ENOSPC, f"disk full while writing checkpoint {str(path)!r}: free some space and "
                                        "rerun (the file there, if any, is unchanged)") from None
        raise


def is_torch_file(path: Path) -> bool:
    """Whether ``path`` is a file ``torch.save`` wrote (a zip archive holding ``data.pkl``): a
    checkpoint, perhaps another program's, that may be replaced; any other file is the user's."""
    try:
        with zipfile.ZipFile(path) as archive:
            return any(name.endswith("/data.pkl") or name == "data.pkl" for name in archive.namelist())
    except (zipfile.BadZipFile, OSError):
        return False


def _damaged_record(path: Path) -> str | None:
    """The first record of ``torch.save``'s zip archive whose bytes fail their stored CRC-32, if
    any; None also for a file that is no zip archive (``torch.load`` then names the problem)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return archive.testzip()
    except Exception:  # noqa: BLE001 - not readable as a zip (compressed, encrypted, cut): torch.load names it
        return None


def _classes_fix(stored: tuple[str, ...], expected: tuple[str, ...]) -> str:
    """What to do about a checkpoint whose classes are not those expected (the order counts:
    output k is the probability of the k-th stored class)."""
    missing, unknown = class_differences(stored, expected)
    if not missing and not unknown and len(stored) == len(expected):
        return ("the same names in another order: load it with classes=None and reorder its probabilities, "
                f"p[..., {[stored.index(name) for name in expected]}] (output k is the k-th of its classes), "
                "or retrain with the expected order")
    said = " and ".join(([f"lacks {', '.join(map(repr, missing))}"] if missing else []) +
                        ([f"has {', '.join(map(repr, unknown))} besides"] if unknown else []))
    return f"{'it ' + said + ': ' if said else ''}use a checkpoint trained on these classes"


def load_checkpoint(
    path: str | os.PathLike[str], classes: tuple[str, ...] | None = TERRAIN_NAMES, sample_rate: int | None = 44_100,
) -> Loaded:
    """Load a checkpoint; ``classes`` / ``sample_rate`` (None: accept any) must match it.

    Raises
    ------
    CheckpointError
        For a missing, truncated or foreign file, or a class list or sample rate that differs.
    """
    p = resolve_checkpoint(path)  # a shipped model's name works here too
    if p.is_dir():
        raise CheckpointError(f"checkpoint {str(p)!r} is a folder; give the .pt file (e.g. one written by "
                              "train-classifier --out)")
    if not p.is_file():
        raise CheckpointError(f"checkpoint {str(p)!r} does not exist; give the path of a .pt file written by "
                              "train-classifier, or a shipped model's name: clean, noise-aware or mic-robust")
    damaged = _damaged_record(p)
    if damaged is not None:  # torch.load reads a record's bytes without its checksum: the weights would be wrong
        raise CheckpointError(f"{p}: a damaged checkpoint: its record {damaged!r} fails its CRC check (the file's "
                              "bytes changed after it was written); retrain or copy it again")
    try:
        payload = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for damaged files
        # The error's type only: torch's text advises weights_only=False, which does not apply here.
        raise CheckpointError(f"{p}: not a readable checkpoint, truncated, corrupt or another kind of file "
                              f"({type(err).__name__}); retrain or copy it again") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"{p}: not a terrain-gym DCNN checkpoint (format {found!r}, expected {FORMAT!r})")
    missing = [k for k in ("classes", "frontend_config", "model_config", "model_state", "frontend_state")
               if not isinstance(payload.get(k), (dict, list, tuple))]
    missing += [k for k, kind in (("code_version", str), ("data_manifest_id", str), ("extra", dict))
                if not isinstance(payload.get(k), kind)]
    if missing:
        raise CheckpointError(f"{p}: a damaged checkpoint: {', '.join(missing)} missing or not readable; "
                              "retrain or copy it again")
    stored = tuple(payload["classes"])
    if classes is not None and stored != tuple(classes):
        raise CheckpointError(f"{p}: the checkpoint is for classes {list(stored)}, but {list(classes)} are "
                              f"expected; {_classes_fix(stored, tuple(classes))}")
    # Checkpoints written before the normalisation option used the literal S / max S.
    try:
        fe_config = FrontEndConfig(**{"normalisation": "ratio", **payload["frontend_config"]})
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{p}: a damaged checkpoint: its front-end settings do not load ({err}); "
                              "retrain or copy it again") from None
    if sample_rate is not None and fe_config.sample_rate != sample_rate:
        raise CheckpointError(f"{p}: the checkpoint expects {fe_config.sample_rate} Hz audio, not {sample_rate!r} Hz")
    if fe_config.n_fft > MAX_N_FFT:  # the front end's window is n_fft floats, in no state to check its shape by
        raise CheckpointError(f"{p}: a damaged checkpoint: its front end's n_fft of {fe_config.n_fft:,} is beyond "
                              f"{MAX_N_FFT:,} (terrain-gym trains with 2,048); retrain or copy it again")
    try:
        config = DCNNConfig(**payload["model_config"])
        _check_shapes(config, payload["model_state"])
        model = DCNN(config)
        model.load_state_dict(payload["model_state"])
        frontend = FrontEnd(fe_config)
        # Checkpoints before 0.29.0 have no feature_scale: theirs is ones, what they were used with.
        frontend.load_state_dict({"feature_scale": frontend.feature_scale, **payload["frontend_state"]})
        model.config.check_input(fe_config)
    except (TypeError, ValueError, RuntimeError, KeyError) as err:
        raise CheckpointError(f"{p}: the weights do not fit the stored configuration ({err})") from None
    bad = _non_finite_weights(model, frontend)
    if bad:  # would give NaN beliefs
        raise CheckpointError(f"{p}: {bad} (a diverged training run?); retrain, e.g. with a lower --lr or "
                              "--clip-grad-norm")
    meta = {k: payload[k] for k in ("code_version", "classes", "model_config", "frontend_config",
                                     "data_manifest_id", "extra")}
    return Loaded(model.eval(), frontend.eval(), meta)
