"""ONNX export (PyTorch side): one step of the LSTM with its state as explicit inputs and outputs.

The exported graph takes raw units (pressure in bar, strain in V) and gives curvature in 1/mm: the
normalisation is folded into the graph, so the live stage feeds a frame's values as they come and
cannot get the statistics wrong; the model card lists them anyway. Inputs `x` (1, 2), `h` (1, H),
`c` (1, H); outputs `curvature` (1, 1), `h_out`, `c_out`. The feed-forward baseline is exported the
same way without the state. Opset 17 with the TorchScript exporter (`dynamo=False`): the dynamo
exporter needs `onnxscript`, which the product does not otherwise use.
"""

from __future__ import annotations

import io
import json
import warnings

import numpy as np

from softtwin.statemodel.dataset import INPUT_CHANNELS, INPUT_UNITS
from softtwin.statemodel.split import Block, Normaliser

OPSET = 17
MODEL_FORMAT = "softtwin.state-model/1"
OUTPUT_NAME = "curvature_per_mm"


def _wrappers(torch):
    nn = torch.nn

    class _Affine(nn.Module):
        def __init__(self, norm: Normaliser) -> None:
            super().__init__()
            self.register_buffer("x_mean", torch.tensor(norm.input_mean, dtype=torch.float32))
            self.register_buffer("x_std", torch.tensor(norm.input_std, dtype=torch.float32))
            self.y_mean = float(norm.target_mean)
            self.y_std = float(norm.target_std)

    class LstmStep(_Affine):
        def __init__(self, net, norm: Normaliser) -> None:
            super().__init__(norm)
            self.lstm, self.head = net.lstm, net.head

        def forward(self, x, h, c):
            z = (x - self.x_mean) / self.x_std
            y, (h2, c2) = self.lstm(z.unsqueeze(1), (h.unsqueeze(0), c.unsqueeze(0)))
            return self.head(torch.cat([y[:, 0], z], dim=-1)) * self.y_std + self.y_mean, h2[0], c2[0]

    class FfnnStep(_Affine):
        def __init__(self, net, norm: Normaliser) -> None:
            super().__init__(norm)
            self.net = net.net

        def forward(self, x):
            return self.net((x - self.x_mean) / self.x_std) * self.y_std + self.y_mean

    return LstmStep, FfnnStep


def _metadata(kind: str, extra: dict) -> dict[str, str]:
    meta = {"format": MODEL_FORMAT, "kind": kind, "input_names": json.dumps(list(INPUT_CHANNELS)),
            "input_units": json.dumps(list(INPUT_UNITS)), "output_name": OUTPUT_NAME, "output_units": "1/mm"}
    meta.update({k: v if isinstance(v, str) else json.dumps(v) for k, v in extra.items()})
    return meta


def _export(torch, module, args, input_names, output_names, metadata: dict[str, str]) -> bytes:
    # lazy: pulls in onnx
    import onnx

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation and batch-size notes
        torch.onnx.export(module, args, buf, dynamo=False, opset_version=OPSET, input_names=input_names,
                          output_names=output_names, do_constant_folding=True)
    model = onnx.load_from_string(buf.getvalue())
    for k, v in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    model.producer_name = "softtwin train-lstm"
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString()


def export_lstm(torch, net, norm: Normaliser, metadata: dict) -> bytes:
    """The single-step LSTM as ONNX bytes, checked with `onnx.checker`."""
    LstmStep, _ = _wrappers(torch)
    hidden = net.lstm.hidden_size
    step = LstmStep(net, norm).eval()
    z = torch.zeros(1, hidden)
    return _export(torch, step, (torch.zeros(1, 2), z, z.clone()), ["x", "h", "c"], ["curvature", "h_out", "c_out"],
                   _metadata("lstm", {"hidden": hidden, **metadata}))


def export_ffnn(torch, net, norm: Normaliser, metadata: dict) -> bytes:
    _, FfnnStep = _wrappers(torch)
    step = FfnnStep(net, norm).eval()
    return _export(torch, step, (torch.zeros(1, 2),), ["x"], ["curvature"], _metadata("ffnn", metadata))


def verify_lstm(torch, net, norm: Normaliser, model_bytes: bytes, block: Block, warmup: int,
                max_samples: int = 2000) -> float:
    """Largest |ONNX Runtime step by step - PyTorch over the sequence| (1/mm) over a block's pieces."""
    # lazy: runtime.py imports this module
    from softtwin.statemodel.runtime import StateModelRuntime
    from softtwin.statemodel.train import predict_lstm

    rt = StateModelRuntime(model_bytes)
    worst, seen = 0.0, 0
    reference = predict_lstm(torch, net, block, norm, warmup)
    for piece, ref in zip(block.pieces, reference):
        n = min(len(piece), max_samples - seen)
        if n <= 0:
            break
        rt.reset()
        got = np.array([rt.step(x) for x in piece.inputs[:n]])
        worst = max(worst, float(np.max(np.abs(got - ref[:n]))))
        seen += n
    return worst
