"""Training-side tests: ONNX export parity against PyTorch, and a one-epoch
`pointgrasp train` run on a tiny generated set. Skipped without PyTorch
(the optional `pointgrasp[train]` extra)."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip(
    "torch", reason="PyTorch not installed: pip install 'pointgrasp[train]'"
)

from pointgrasp.segmentation import DEFAULT_ARCH, OnnxPartSegmenter, batch_inputs, prepare_object  # noqa: E402
from pointgrasp.train.export import export_onnx, parity  # noqa: E402
from pointgrasp.train.model import PointNet2Seg  # noqa: E402


def _random_model(seed: int) -> PointNet2Seg:
    torch.manual_seed(seed)
    model = PointNet2Seg(DEFAULT_ARCH)
    for m in model.modules():  # non-trivial batch-norm statistics, so folding is exercised
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    return model.eval()


def _fixed_feed() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(42)
    plane = np.array([0.0, -0.7071, -0.7071, 0.3])
    objs = []
    for n, size in ((3000, 0.05), (400, 0.02), (5, 0.01)):
        pts = (rng.normal(size=(n, 3)) * size + [0.0, 0.05, 0.4]).astype(np.float32)
        objs.append(prepare_object(pts, plane))
    return batch_inputs(objs)


def test_onnx_export_matches_pytorch(tmp_path):
    model = _random_model(0)
    path = export_onnx(model, tmp_path / "m.onnx")
    diff = parity(model, path, _fixed_feed())
    assert diff < 1e-4, diff
    OnnxPartSegmenter(path).load()  # passes the runtime's own checks


def test_gather_matches_indexing():
    from pointgrasp.train.model import gather

    feat = torch.arange(2 * 5 * 3, dtype=torch.float32).reshape(2, 5, 3)
    idx = torch.tensor([[[0, 4], [2, 2]], [[1, 3], [4, 0]]])
    out = gather(feat, idx)
    for b in range(2):
        assert torch.equal(out[b], feat[b][idx[b]])


@pytest.mark.slow
def test_train_cli_one_epoch_exports_a_loadable_model(tmp_path, capsys):
    from pointgrasp.synth.scene import ycb_dir

    if not ycb_dir().is_dir():
        pytest.skip(f"YCB meshes not found at {ycb_dir()}")
    import argparse

    from pointgrasp.train import cli

    parser = argparse.ArgumentParser()
    cli.add_parser(parser.add_subparsers())
    out = tmp_path / "tiny.onnx"
    args = parser.parse_args(
        ["train", "--data-dir", str(tmp_path / "data"), "--train-frames", "3", "--test-frames", "2",
         "--heldout-frames", "1", "--epochs", "1", "--batch-size", "4", "--out", str(out)]
    )  # fmt: skip
    assert args.func(args) == 0
    seg = OnnxPartSegmenter(out).load()
    assert seg.arch == DEFAULT_ARCH
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["training"]["parity_max_abs_logit_diff"] < 1e-4
    assert "overall" in card["metrics"]["test_ycb"]
    assert "handle (overall)" in capsys.readouterr().out
