"""An ensemble of small UNets over the egocentric observed-map crop (issue 16, item 2).

Each member maps (B, NUM_INPUT_CHANNELS, H, W) -> class logits (B, NUM_CLASSES, H, W) and a
height (B, 1, H, W) in units of classes.HEIGHT_SCALE.  The ensemble's mean softmax is the class
distribution; its spread (the mean total-variation distance of the members from the mean) is the
epistemic part of the confidence (L2M's ensemble of small UNets).

Weights file (``save_weights`` / ``load_weights``): a torch ``state_dict`` archive with a
``meta`` dict (architecture, class names, input channels, a format version) checked on load, so a
file for another class set fails with a clear error instead of predicting nonsense.
"""

import dataclasses

import torch
from torch import nn

from systems.imagination.world_models.wm_net import classes as C

FORMAT_VERSION = 1


@dataclasses.dataclass(kw_only=True)
class NetConfig:
    members: int = 3  # ensemble size
    base: int = 8  # channels of the first level (x2 per level): 8-16-32-64, ~123k parameters per member
    levels: int = 3  # down-sampling levels (64 -> 8 cells at the bottom)
    dropout: float = 0.1  # dropout at the bottleneck (training only; inference is deterministic)


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.GroupNorm(4, cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, padding=1), nn.GroupNorm(4, cout), nn.ReLU(inplace=True))


class UNet(nn.Module):
    def __init__(self, cfg: NetConfig):
        super().__init__()
        ch = [cfg.base * 2 ** k for k in range(cfg.levels + 1)]
        self.inc = _block(C.NUM_INPUT_CHANNELS, ch[0])
        self.down = nn.ModuleList(_block(ch[k], ch[k + 1]) for k in range(cfg.levels))
        self.drop = nn.Dropout2d(cfg.dropout)
        self.up = nn.ModuleList(nn.ConvTranspose2d(ch[k + 1], ch[k], 2, stride=2) for k in reversed(range(cfg.levels)))
        self.dec = nn.ModuleList(_block(2 * ch[k], ch[k]) for k in reversed(range(cfg.levels)))
        self.head = nn.Conv2d(ch[0], C.NUM_CLASSES + 1, 1)

    def forward(self, x: torch.Tensor):
        skips = [self.inc(x)]
        h = skips[0]
        for d in self.down:
            h = d(nn.functional.max_pool2d(h, 2))
            skips.append(h)
        h = self.drop(skips.pop())
        for up, dec in zip(self.up, self.dec):
            h = dec(torch.cat([up(h), skips.pop()], 1))
        out = self.head(h)
        return out[:, :C.NUM_CLASSES], out[:, C.NUM_CLASSES:]


class Ensemble(nn.Module):
    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        self.members = nn.ModuleList(UNet(cfg) for _ in range(cfg.members))

    def forward(self, x: torch.Tensor):
        """(logits (M, B, K, H, W), height (M, B, 1, H, W))."""
        outs = [m(x) for m in self.members]
        return torch.stack([o[0] for o in outs]), torch.stack([o[1] for o in outs])

    @torch.no_grad()
    def predict(self, x: torch.Tensor):
        """(mean class probabilities (B, K, H, W), height (B, H, W) in metres, spread (B, H, W) in
        [0, 1]) in eval mode."""
        was = self.training
        self.eval()
        logits, height = self(x)
        self.train(was)
        p = torch.softmax(logits, 2)
        pm = p.mean(0)
        spread = 0.5 * (p - pm[None]).abs().sum(2).mean(0)
        h = (height.mean(0)[:, 0].clamp(0, 1.25)) * C.HEIGHT_SCALE
        return pm, h, spread


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def save_weights(model: Ensemble, path, extra: dict | None = None) -> None:
    meta = {"format": FORMAT_VERSION, "net": dataclasses.asdict(model.cfg), "classes": list(C.CLASS_NAMES),
            "input_channels": C.NUM_INPUT_CHANNELS, **(extra or {})}
    torch.save({"meta": meta, "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()}}, str(path))


class WeightsError(RuntimeError):
    """The weights file is missing, unreadable or for another architecture / class set."""


def load_weights(path) -> tuple:
    """(Ensemble in eval mode, meta dict).  Raises WeightsError with a one-line reason."""
    import os
    path = str(path)
    if not os.path.isfile(path):
        raise WeightsError(f"learned world model weights not found: {path} (train them with "
                           "scripts/train_world_model.py or restore models/world_model/ from git)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file
        raise WeightsError(f"learned world model weights unreadable: {path}: {type(e).__name__}: "
                           f"{str(e).splitlines()[0][:160] if str(e) else ''}") from None
    if not isinstance(blob, dict) or "meta" not in blob or "state_dict" not in blob:
        raise WeightsError(f"learned world model weights {path}: not a weights archive of this project")
    meta = blob["meta"]
    if meta.get("format") != FORMAT_VERSION or list(meta.get("classes", [])) != list(C.CLASS_NAMES) \
            or meta.get("input_channels") != C.NUM_INPUT_CHANNELS:
        raise WeightsError(f"learned world model weights {path}: made for another format / class set / input "
                           f"(format {meta.get('format')}, {len(meta.get('classes', []))} classes)")
    try:
        model = Ensemble(NetConfig(**meta["net"]))
        model.load_state_dict(blob["state_dict"])
    except Exception as e:  # noqa: BLE001 - shape mismatch, missing keys
        raise WeightsError(f"learned world model weights {path}: do not fit the network: "
                           f"{type(e).__name__}: {str(e).splitlines()[0][:160]}") from None
    for p in model.parameters():
        if not torch.all(torch.isfinite(p)):
            raise WeightsError(f"learned world model weights {path}: non-finite parameters")
    model.eval()
    return model, meta
