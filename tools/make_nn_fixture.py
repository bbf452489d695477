#!/usr/bin/env python3
"""Golden outputs of torch's own layers for the pure-Rust inference parity test.

    python tools/make_nn_fixture.py --out crates/empose-nn/tests/data/nn_golden

Writes `<out>.safetensors` (weights, PyTorch names) and `<out>.npz` (inputs and
outputs): a 2-layer unidirectional LSTM, a Linear, a BatchNorm1d in eval mode with
non-trivial running statistics, and a PReLU, evaluated by torch in float32.
"""
import argparse
import os

import numpy as np
import torch
from safetensors.torch import save_file


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    torch.manual_seed(3)
    lstm = torch.nn.LSTM(input_size=7, hidden_size=5, num_layers=2, batch_first=True)
    lin = torch.nn.Linear(5, 6)
    bn = torch.nn.BatchNorm1d(6)
    bn.running_mean.uniform_(-0.5, 0.5)
    bn.running_var.uniform_(0.5, 2.0)
    bn.weight.data.uniform_(0.5, 1.5)
    bn.bias.data.uniform_(-0.2, 0.2)
    bn.eval()
    prelu = torch.nn.PReLU(6, init=0.2)
    prelu.weight.data.uniform_(0.05, 0.4)
    x = torch.randn(2, 9, 7)  # batch 2, 9 frames
    with torch.no_grad():
        h, _ = lstm(x)
        y = prelu(bn(lin(h.reshape(-1, 5)))).reshape(2, 9, 6)
    weights = {f"lstm.{k}": v.contiguous() for k, v in lstm.state_dict().items()}
    weights |= {f"lin.{k}": v for k, v in lin.state_dict().items()}
    weights |= {f"bn.{k}": v.float() for k, v in bn.state_dict().items() if k != "num_batches_tracked"}
    weights |= {f"prelu.{k}": v for k, v in prelu.state_dict().items()}
    save_file(weights, args.out + ".safetensors")
    np.savez(args.out + ".npz", x=x.numpy(), lstm_out=h.numpy(), y=y.numpy())
    for p in (args.out + ".safetensors", args.out + ".npz"):
        os.chmod(p, 0o644)


if __name__ == "__main__":
    main()
