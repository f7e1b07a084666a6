"""``SteerablePolicy``: a trained checkpoint behind ``predict_chunk``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from finevla_policy import checkpoint as ck
from finevla_policy.config import PolicyConfig, resolve_device
from finevla_policy.model import Batch, SteerableModel
from finevla_policy.normalize import QuantileNorm
from finevla_policy.text import TextCache, TextEncoder, TextFeatures


class SteerablePolicy:
    """Attributes: ``chunk_len``, ``exec_horizon``, ``state_dim``, ``action_dim``, ``config``
    (the checkpoint's config.json). ``predict_chunk`` works in canonical units."""

    def __init__(self, model: SteerableModel, state_norm: QuantileNorm,
                 action_norm: QuantileNorm, config: dict[str, Any], device: str = "cpu",
                 text_encoder: Any = None, text_cache: TextCache | None = None) -> None:
        device = resolve_device(device, "policy device")
        self.model = model.to(device).eval()
        self.state_norm, self.action_norm = state_norm, action_norm
        self.config = config
        self.device = device
        self.chunk_len = model.cfg.chunk_len
        self.exec_horizon = model.cfg.exec_horizon
        self.state_dim = model.cfg.state_dim
        self.action_dim = model.cfg.action_dim
        self._encoder = text_encoder
        self._cache = text_cache
        self._text: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.cameras = list(model.cfg.cameras)
        self.image_size = int(model.cfg.image_size)  # the closed-loop env renders at this size
        self._image_encoder = None  # the frozen EfficientNet, built on first use

    @classmethod
    def load(cls, path: Path, device: str = "cpu",
             text_cache_dir: Path | None = None) -> SteerablePolicy:
        path = Path(path)
        if not path.is_dir():
            raise ck.CheckpointError(f"checkpoint: {path} is not a folder")
        cfg = ck.read_config(path)
        try:
            pcfg = PolicyConfig.from_dict(cfg["policy"])
        except (TypeError, ValueError) as exc:
            raise ck.CheckpointError(f"checkpoint: {path / ck.CONFIG_FILE}: policy: {exc}") from exc
        s_norm, a_norm = ck.read_norms(path)
        model = SteerableModel(pcfg)
        weights = ck.load_weights(path / ck.MODEL_FILE)
        try:
            model.load_state_dict(weights)
        except RuntimeError as exc:
            raise ck.CheckpointError(f"checkpoint: {path / ck.MODEL_FILE} does not match "
                                     f"{path / ck.CONFIG_FILE}: {exc}") from exc
        cache = None if text_cache_dir is None else TextCache(text_cache_dir,
                                                              pcfg.max_text_tokens)
        return cls(model, s_norm, a_norm, cfg, device, text_cache=cache)

    def _features(self, texts: list[str]) -> TextFeatures:
        if self._cache is not None:
            return self._cache.get(texts)
        missing = [t for t in dict.fromkeys(texts) if t not in self._text]
        if missing:
            if self._encoder is None:
                self._encoder = TextEncoder(self.model.cfg.max_text_tokens)
            f = self._encoder.encode(missing)
            for i, t in enumerate(missing):
                n = int(f.mask[i].sum())
                self._text[t] = (f.tokens[i, :n], f.pooled[i])
        width = max(len(self._text[t][0]) for t in texts)
        tokens = np.zeros((len(texts), width, self.model.cfg.text_dim), np.float32)
        mask = np.zeros((len(texts), width), bool)
        for i, t in enumerate(texts):
            tok = self._text[t][0]
            tokens[i, : len(tok)], mask[i, : len(tok)] = tok, True
        return TextFeatures(tokens, mask, np.stack([self._text[t][1] for t in texts]))

    def _images(self, images, n: int) -> torch.Tensor | None:
        """The camera inputs built as in training (resize, then the frozen encoder)."""
        cfg = self.model.cfg
        if not cfg.cameras:
            return None
        if cfg.image_encoder == "efficientnet_lite0" and self._image_encoder is None:
            from finevla_policy.vision import FrozenImageEncoder

            self._image_encoder = FrozenImageEncoder(cfg.image_size, cfg.image_grid,
                                                     self.device)
        from finevla_policy.vision import live_image_inputs

        return torch.from_numpy(live_image_inputs(images, cfg, n, self._image_encoder))

    def predict_chunk(self, state: np.ndarray, instruction: str | list[str],
                      guidance: float = 1.0, seed: int | None = None,
                      images: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """state [Ds] or [B, Ds] (canonical units) -> actions [H, Da] or [B, H, Da]
        (canonical units). guidance 1 = conditional; > 1 = classifier-free guidance.
        ``images`` (policies with cameras, ``self.cameras``): camera -> one image or a batch
        of B, [H, W, 3] / [3, H, W] uint8 at any size (resized as the frame cache does)."""
        state = np.asarray(state, np.float32)
        single = state.ndim == 1
        states = state[None] if single else state
        if states.ndim != 2 or states.shape[1] != self.state_dim:
            raise ValueError(f"predict_chunk: state has shape {state.shape}, expected "
                             f"[{self.state_dim}] or [B, {self.state_dim}]")
        texts = [instruction] * len(states) if isinstance(instruction, str) else list(instruction)
        if len(texts) != len(states):
            raise ValueError(f"predict_chunk: {len(texts)} instructions for {len(states)} states")
        f = self._features(texts)
        batch = Batch(torch.from_numpy(self.state_norm.normalize(states)),
                      torch.from_numpy(f.tokens), torch.from_numpy(f.mask),
                      torch.from_numpy(f.pooled),
                      images=self._images(images, len(states))).to(self.device)
        gen = None
        if seed is not None:
            gen = torch.Generator(self.device).manual_seed(int(seed))
        out = self.model.sample(batch, guidance, gen).float().cpu().numpy()
        out = self.action_norm.denormalize(out)
        return out[0] if single else out
