"""Export a trained :class:`~pointgrasp.train.model.PointNet2Seg` to ONNX.

What: builds the ONNX graph node by node with ``onnx.helper`` from the
model's weights (batch-norm folded into the preceding MatMul), instead of
tracing — the graph is then exactly the documented one, independent of the
PyTorch exporter's version: standard opset-17 operators only (GatherND with
``batch_dims=1``, Sub, Mul, Concat, MatMul, Add, Relu, ReduceMax,
ReduceSum, Unsqueeze), static point counts, a symbolic batch axis. The
architecture JSON goes into the metadata (key ``pointgrasp.arch``).

:func:`parity` runs PyTorch (eval mode) and ONNX Runtime on the same inputs
and returns the largest absolute logit difference (the export gate is
< 1e-4).

Complexity: O(parameters) to build; the graph has ~10 nodes per layer.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from pointgrasp.segmentation import ARCH_KEY, Arch, input_spec

__all__ = ["OPSET", "build_onnx", "export_onnx", "parity"]

OPSET = 17


class _Graph:
    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self._n = 0

    def name(self, stem: str) -> str:
        self._n += 1
        return f"{stem}_{self._n}"

    def const(self, stem: str, value: np.ndarray) -> str:
        n = self.name(stem)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(value), n))
        return n

    def op(self, op_type: str, inputs: list[str], stem: str | None = None, **attrs: Any) -> str:
        out = self.name(stem or op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], name=out, **attrs))
        return out

    def gather(self, feat: str, idx: str) -> str:
        """feat (B, P, C), idx (B, ...) int64 → (B, ..., C)."""
        axis = self.const("axis_last", np.array([-1], dtype=np.int64))
        return self.op(
            "GatherND", [feat, self.op("Unsqueeze", [idx, axis])], "gather", batch_dims=1
        )


def _folded(linear: Any, bn: Any) -> tuple[np.ndarray, np.ndarray]:
    """(W (in, out), b (out,)) of Linear(bias=False) → BatchNorm1d in eval mode."""
    w = linear.weight.detach().cpu().double().numpy()
    scale = (
        bn.weight.detach().cpu().double() / (bn.running_var.detach().cpu().double() + bn.eps).sqrt()
    ).numpy()
    bias = (
        bn.bias.detach().cpu().double().numpy()
        - bn.running_mean.detach().cpu().double().numpy() * scale
    )
    return (w * scale[:, None]).T.astype(np.float32), bias.astype(np.float32)


def _mlp(g: _Graph, x: str | list[tuple[str, int]], mlp: Any, stem: str) -> str:
    """Shared MLP; ``x`` a tensor name or, for the first layer, a list of
    (tensor, channels) whose concatenation is the input (a broadcast global
    feature then needs no Expand: its MatMul is added)."""
    for layer, (lin, bn) in enumerate(zip(mlp.linears, mlp.norms)):
        w, b = _folded(lin, bn)
        if isinstance(x, list):
            acc, row = None, 0
            for name, c in x:
                term = g.op("MatMul", [name, g.const(f"{stem}_w{layer}", w[row : row + c])])
                acc = term if acc is None else g.op("Add", [acc, term])
                row += c
            assert acc is not None and row == w.shape[0]
            y = acc
        else:
            y = g.op("MatMul", [x, g.const(f"{stem}_w{layer}", w)])
        x = g.op("Relu", [g.op("Add", [y, g.const(f"{stem}_b{layer}", b)])], f"{stem}_relu")
    assert isinstance(x, str)
    return x


def build_onnx(model: Any) -> onnx.ModelProto:
    """The ONNX graph of ``model`` (a PointNet2Seg; read in eval mode)."""
    arch: Arch = model.arch
    g = _Graph()
    xyz = "points"
    levels_xyz, levels_feat, feat_c = [xyz], [xyz], [3]
    for i, (s, mlp) in enumerate(zip(arch.sa, model.sa), start=1):
        pts, feat = levels_xyz[-1], levels_feat[-1]
        centers = g.gather(pts, f"sa{i}_centers")
        grouped = g.gather(pts, f"sa{i}_groups")
        ax2 = g.const("axis2", np.array([2], dtype=np.int64))
        rel = g.op("Sub", [grouped, g.op("Unsqueeze", [centers, ax2])])
        rel = g.op(
            "Mul",
            [rel, g.const("inv_radius", np.array(arch.scale_m / s.radius_m, dtype=np.float32))],
        )
        x = g.op("Concat", [rel, g.gather(feat, f"sa{i}_groups")], axis=-1)
        y = _mlp(g, x, mlp, f"sa{i}")
        levels_xyz.append(centers)
        levels_feat.append(g.op("ReduceMax", [y], f"sa{i}_pool", axes=[2], keepdims=0))
        feat_c.append(mlp.c_out)
    n = len(arch.sa)
    coarse, coarse_c = levels_feat[-1], feat_c[-1]
    for j, mlp in enumerate(model.fp):
        level = n - j
        gathered = g.gather(coarse, f"fp{level}_index")
        last = g.const("axis_last", np.array([-1], dtype=np.int64))
        weighted = g.op("Mul", [gathered, g.op("Unsqueeze", [f"fp{level}_weight", last])])
        interp = g.op(
            "ReduceSum", [weighted, g.const("axis2", np.array([2], dtype=np.int64))], keepdims=0
        )
        parts = [(interp, coarse_c), (levels_feat[level - 1], feat_c[level - 1])]
        if j == 0 and arch.global_feature:
            parts.append(
                (
                    g.op("ReduceMax", [levels_feat[-1]], "global_pool", axes=[1], keepdims=1),
                    feat_c[-1],
                )
            )
        coarse = _mlp(g, parts, mlp, f"fp{level}")
        coarse_c = mlp.c_out
    w = model.head.weight.detach().cpu().numpy().T.astype(np.float32)
    b = model.head.bias.detach().cpu().numpy().astype(np.float32)
    y = g.op("MatMul", [coarse, g.const("head_w", w)])
    g.nodes.append(helper.make_node("Add", [y, g.const("head_b", b)], ["logits"], name="logits"))

    def vi(name: str, shape: tuple[int | str, ...], dtype: str) -> onnx.ValueInfoProto:
        t = TensorProto.FLOAT if dtype == "float32" else TensorProto.INT64
        return helper.make_tensor_value_info(name, t, list(shape))

    inputs = [vi(k, shape, dt) for k, (shape, dt) in input_spec(arch).items()]
    outputs = [vi("logits", ("batch", arch.num_points, arch.classes), "float32")]
    graph = helper.make_graph(g.nodes, "pointgrasp_handle_seg", inputs, outputs, g.inits)
    m = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="pointgrasp"
    )
    m.ir_version = 8
    helper.set_model_props(m, {ARCH_KEY: arch.to_json()})
    onnx.checker.check_model(m, full_check=True)
    return m


def export_onnx(
    model: Any, path: str | os.PathLike[str], *, extra_metadata: dict[str, str] | None = None
) -> Path:
    """Write ``model`` as ONNX to ``path`` (parents created); returns the path."""
    model.eval()
    m = build_onnx(model)
    if extra_metadata:
        props = {p.key: p.value for p in m.metadata_props}
        props.update(extra_metadata)
        helper.set_model_props(m, props)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(m, str(out))
    return out


def parity(model: Any, path: str | os.PathLike[str], feed: dict[str, np.ndarray]) -> float:
    """Max |logit(PyTorch) − logit(ONNX Runtime)| on ``feed``."""
    import onnxruntime as ort
    import torch

    model.eval()
    with torch.no_grad():
        ref = model({k: torch.from_numpy(v) for k, v in feed.items()}).numpy()
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (got,) = sess.run(["logits"], feed)
    return float(np.abs(ref - got).max())
