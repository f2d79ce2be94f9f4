"""The PointNet++ SSG body/handle segmenter in PyTorch (training only).

What: the network of :mod:`pointgrasp.segmentation` — set abstraction by
shared MLPs over ball-query groups with max pooling, feature propagation by
inverse-distance 3-NN interpolation, a per-point 2-class head — written so
that every operation has a one-to-one ONNX counterpart in
:mod:`pointgrasp.train.export` (Linear ↔ MatMul with batch-norm folded,
max ↔ ReduceMax, batched index gathers ↔ GatherND with ``batch_dims=1``).
The sampling/grouping indices are inputs, computed in Rust.

Reference: Qi et al., PointNet++ (NeurIPS 2017), Sec. 3.2-3.4, SSG variant.

Complexity: per object Σ_levels S·K·(MLP MACs) + Σ_FP Q·(MLP MACs); about
60 MMAC at :data:`pointgrasp.segmentation.DEFAULT_ARCH`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pointgrasp.segmentation import Arch, input_spec

__all__ = ["PointNet2Seg", "gather"]


def gather(feat: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``out[b, ...] = feat[b, idx[b, ...]]`` for feat (B, P, C), idx (B, ...)."""
    b, p, c = feat.shape
    offs = (torch.arange(b, device=feat.device) * p).view(b, *([1] * (idx.dim() - 1)))
    return feat.reshape(b * p, c)[(idx + offs).reshape(-1)].reshape(*idx.shape, c)


class SharedMLP(nn.Module):
    """Point-wise Linear → BatchNorm → ReLU layers over the last axis."""

    def __init__(self, c_in: int, widths: Sequence[int]):
        super().__init__()
        self.linears = nn.ModuleList()
        self.norms = nn.ModuleList()
        for w in widths:
            self.linears.append(nn.Linear(c_in, w, bias=False))
            self.norms.append(nn.BatchNorm1d(w, eps=1e-5, momentum=0.05))
            c_in = w
        self.c_out = c_in

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        y = x.reshape(-1, x.shape[-1])
        for lin, bn in zip(self.linears, self.norms):
            y = torch.relu(bn(lin(y)))
        return y.reshape(*lead, self.c_out)


class PointNet2Seg(nn.Module):
    """Inputs as :func:`pointgrasp.segmentation.input_spec` (a dict of
    tensors); output logits (B, N, 2)."""

    def __init__(self, arch: Arch, *, dropout: float = 0.3):
        super().__init__()
        arch.validate()
        self.arch = arch
        self.sa = nn.ModuleList()
        c_feat = 3  # level-0 features: the network coordinates themselves
        feats = [c_feat]
        for s in arch.sa:
            mlp = SharedMLP(3 + c_feat, s.mlp)
            self.sa.append(mlp)
            c_feat = mlp.c_out
            feats.append(c_feat)
        self.fp = nn.ModuleList()
        c_coarse = feats[-1]
        n = len(arch.sa)
        for j, widths in enumerate(arch.fp):
            level = n - j  # fp{level}: from SA level `level` to level-1
            c_in = c_coarse + feats[level - 1]
            if j == 0 and arch.global_feature:
                c_in += feats[-1]
            mlp = SharedMLP(c_in, widths)
            self.fp.append(mlp)
            c_coarse = mlp.c_out
        self.dropout = nn.Dropout(dropout)
        self.head = nn.Linear(c_coarse, arch.classes)
        self.input_names = list(input_spec(arch))

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        arch = self.arch
        xyz = inputs["points"]
        levels_xyz = [xyz]
        levels_feat = [xyz]
        for i, (s, mlp) in enumerate(zip(arch.sa, self.sa), start=1):
            pts, feat = levels_xyz[-1], levels_feat[-1]
            groups = inputs[f"sa{i}_groups"]
            centers_xyz = gather(pts, inputs[f"sa{i}_centers"])
            rel = (gather(pts, groups) - centers_xyz.unsqueeze(2)) * (arch.scale_m / s.radius_m)
            x = torch.cat([rel, gather(feat, groups)], dim=-1)
            levels_xyz.append(centers_xyz)
            levels_feat.append(mlp(x).amax(dim=2))
        n = len(arch.sa)
        coarse = levels_feat[-1]
        for j, mlp in enumerate(self.fp):
            level = n - j
            idx, w = inputs[f"fp{level}_index"], inputs[f"fp{level}_weight"]
            interp = (gather(coarse, idx) * w.unsqueeze(-1)).sum(dim=2)
            parts = [interp, levels_feat[level - 1]]
            if j == 0 and arch.global_feature:
                g = levels_feat[-1].amax(dim=1, keepdim=True)
                parts.append(g.expand(-1, interp.shape[1], -1))
            coarse = mlp(torch.cat(parts, dim=-1))
        return self.head(self.dropout(coarse))
