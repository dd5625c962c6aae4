"""DCNN-ST and its ablations M1-M4 (Valada & Burgard 2017, section 3.2), one implementation.

Per clip (input ``(bins, frames)``: the frequency bins are the channels of 1-D convolutions
along time): six blocks of [convolution (kernel 3, stride 1) + ReLU, CCCP (1x1 convolution)
+ ReLU], max pooling (kernel 2) after the 2nd, 4th and 6th CCCP; then either a flatten (M1,
M3) or Global Statistical Pooling (M2, M4: max, L2-norm and average pooling over the whole
time axis, combined by an inner-product layer); two fully connected layers with dropout
(fc11, fc12). M3 and M4 run an LSTM over the features of the last ``window`` clips, then one
inner-product layer and softmax; M1 and M2 classify the clip directly.

Layer widths are not given in the paper; ours are in :class:`DCNNConfig` with the reason.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any, NamedTuple

import torch
from torch import nn

from terrain_gym.arguments import check_bool, check_whole

VARIANTS: dict[str, dict[str, bool]] = {
    "m1": {"gsp": False, "lstm": False},  # DCNN
    "m2": {"gsp": True, "lstm": False},   # DCNN + GSP
    "m3": {"gsp": False, "lstm": True},   # DCNN + LSTM
    "m4": {"gsp": True, "lstm": True},    # DCNN + GSP + LSTM = DCNN-ST
}


@dataclass(frozen=True)
class DCNNConfig:
    """Architecture.

    Attributes
    ----------
    n_classes, n_bins, n_frames : output classes and input spectrogram size (200 ms: 7 frames).
    channels : width of every convolution and CCCP layer. 128 keeps a 200 ms DCNN-ST at about
        1 M parameters, trainable on two CPU cores (the paper's widths are unpublished).
    fc_units : width of fc11 and fc12; lstm_units : LSTM hidden size.
    gsp, lstm : the variant switches (see :data:`VARIANTS`).
    window : clips the LSTM looks back over (W; the paper's best: 5 for 200 ms clips).
    dropout : after fc11 and fc12 (the paper: dropout on the inner-product layers, no rate; 0.5 is
        that of Hinton et al. 2012, which it cites).
    """

    n_classes: int = 9
    n_bins: int = 512
    n_frames: int = 7
    channels: int = 128
    fc_units: int = 256
    lstm_units: int = 128
    gsp: bool = True
    lstm: bool = True
    window: int = 5
    dropout: float = 0.5

    def __post_init__(self) -> None:
        least = {"n_classes": 2, "n_bins": 1, "n_frames": 1, "channels": 1, "fc_units": 1, "lstm_units": 1, "window": 1}
        for name, minimum in least.items():
            check_whole(getattr(self, name), f"DCNNConfig.{name}", minimum)  # plain ints: saved in checkpoints
        for name in ("gsp", "lstm"):
            check_bool(getattr(self, name), f"DCNNConfig.{name}")
        if not (isinstance(self.dropout, (int, float)) and 0.0 <= self.dropout < 1.0):
            raise ValueError(f"DCNNConfig.dropout must be a probability in [0, 1), got {self.dropout!r}")

    @classmethod
    def variant(cls, name: str, **overrides: Any) -> "DCNNConfig":
        try:
            flags = VARIANTS[name]
        except KeyError:
            raise ValueError(f"unknown model {name!r}; choose one of: {', '.join(VARIANTS)}") from None
        if set(overrides) & set(flags):  # the name sets them; an override would be dropped silently
            raise ValueError(f"model {name!r} sets gsp={flags['gsp']} and lstm={flags['lstm']}; choose the model "
                             f"with the switches you want ({', '.join(VARIANTS)}) instead of overriding them")
        return replace(cls(**overrides), **flags)

    @property
    def name(self) -> str:
        return next(k for k, v in VARIANTS.items() if v == {"gsp": self.gsp, "lstm": self.lstm})

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def check_input(self, frontend_config: Any) -> None:
        """Raise ``ValueError`` unless the spectrograms of ``frontend_config`` (a
        :class:`~classifiers.frontend.FrontEndConfig`) are the size this model was built for:
        another clip length would classify silently from the wrong number of frames."""
        given = (frontend_config.n_bins, frontend_config.n_frames)
        if given != (self.n_bins, self.n_frames):
            raise ValueError(f"the front end makes {given[0]} x {given[1]} spectrograms (bins x frames; "
                             f"{frontend_config.clip_samples} samples a clip) but the model takes "
                             f"{self.n_bins} x {self.n_frames}; use the front end the model was trained with")


class DCNNOutput(NamedTuple):
    logits: torch.Tensor  # (batch, n_classes): the last clip of each window
    features: torch.Tensor  # (batch, window, fc_units): per-clip features (fc12)


XAVIER_GAIN = math.sqrt(2.0)
"""The paper's Xavier filler, U(-a, a) with a = sqrt(3 / n_in), scaled by the ReLU gain sqrt(2)
(He et al. 2015): unscaled, the signal shrinks to 1/150 of its size over the twelve ReLU
layers and SGD at lr 0.01 did not leave chance level on our data (measured)."""


def _xavier_uniform_fan_in(layer: nn.Conv1d | nn.Linear, gain: float = XAVIER_GAIN) -> None:
    # U(-a, a), a = gain * sqrt(3 / n_in), n_in = in_channels * kernel (Caffe's Xavier filler).
    n_in = layer.in_channels * layer.kernel_size[0] if isinstance(layer, nn.Conv1d) else layer.in_features
    a = gain * math.sqrt(3.0 / n_in)
    nn.init.uniform_(layer.weight, -a, a)
    assert layer.bias is not None  # every layer of the DCNN is built with a bias
    nn.init.zeros_(layer.bias)


def _time_after_pools(frames: int) -> int:
    for _ in range(3):
        frames = math.ceil(frames / 2)  # ceil mode: a 7-frame clip survives three poolings
    return frames


class DCNN(nn.Module):
    """DCNN-ST family; see the module docstring. ``forward`` takes ``(B, bins, frames)`` (one
    clip each) or ``(B, W, bins, frames)`` (windows of clips, the last one is classified)."""

    def __init__(self, config: DCNNConfig = DCNNConfig()) -> None:
        super().__init__()
        self.config = config
        c = config.channels
        layers: list[nn.Module] = []
        in_ch = config.n_bins
        for block in range(6):
            conv = nn.Conv1d(in_ch, c, kernel_size=3, stride=1, padding=1)
            cccp = nn.Conv1d(c, c, kernel_size=1)
            _xavier_uniform_fan_in(conv)
            _xavier_uniform_fan_in(cccp)
            layers += [conv, nn.ReLU(), cccp, nn.ReLU()]
            if block % 2 == 1:
                # Stride 2 (the paper gives the kernel only): 200 ms's 7 frames leave 1, so GSP's three
                # statistics coincide there (README, "Acoustic terrain classification"); the shipped models were trained so.
                layers.append(nn.MaxPool1d(kernel_size=2, ceil_mode=True))
            in_ch = c
        self.convolutions = nn.Sequential(*layers)
        if config.gsp:
            self.gsp_combine = nn.Linear(3 * c, c)  # inner product over [max, L2, mean]
            flat = c
        else:
            flat = c * _time_after_pools(config.n_frames)
        fc11, fc12 = nn.Linear(flat, config.fc_units), nn.Linear(config.fc_units, config.fc_units)
        self.fc = nn.Sequential(
            fc11, nn.ReLU(), nn.Dropout(config.dropout),
            fc12, nn.ReLU(), nn.Dropout(config.dropout),
        )
        if config.lstm:
            self.lstm = nn.LSTM(config.fc_units, config.lstm_units, batch_first=True)
            self.classifier = nn.Linear(config.lstm_units, config.n_classes)
        else:
            self.classifier = nn.Linear(config.fc_units, config.n_classes)
        # The inner-product layers get the same Xavier filler as the convolutions (the paper names it
        # for the convolution and CCCP layers only, and no filler for the rest); torch's default is sqrt(6) times smaller per layer, which
        # left the initial logits at std 0.04 and training at chance for the first epochs
        # (measured). ReLU gain where a ReLU follows; gain 1 for the GSP combination (linear
        # into fc11's input) and the classifier.
        _xavier_uniform_fan_in(fc11)
        _xavier_uniform_fan_in(fc12)
        if config.gsp:
            _xavier_uniform_fan_in(self.gsp_combine, gain=1.0)
        _xavier_uniform_fan_in(self.classifier, gain=1.0)

    def clip_features(self, spec: torch.Tensor) -> torch.Tensor:
        """Per-clip features (fc12 output): ``(B, bins, frames)`` -> ``(B, fc_units)``."""
        x = self.convolutions(spec)  # (B, channels, frames')
        if self.config.gsp:
            pooled = torch.cat([x.amax(dim=-1), x.pow(2).sum(dim=-1).sqrt(), x.mean(dim=-1)], dim=-1)
            x = self.gsp_combine(pooled)
        else:
            x = x.flatten(1)
        return self.fc(x)

    def head(self, features: torch.Tensor) -> torch.Tensor:
        """Logits of the last clip from ``(B, W, fc_units)`` features (W may be shorter than
        the configured window at an episode's start)."""
        if self.config.lstm:
            out, _ = self.lstm(features)  # state starts at zero for each window
            return self.classifier(out[:, -1])
        return self.classifier(features[:, -1])

    def forward(self, spec: torch.Tensor) -> DCNNOutput:
        if spec.dim() == 3:
            spec = spec[:, None]
        b, w = spec.shape[:2]
        features = self.clip_features(spec.reshape(b * w, *spec.shape[2:])).reshape(b, w, -1)
        return DCNNOutput(self.head(features), features)
