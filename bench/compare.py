#!/usr/bin/env python3
"""Side-by-side CPU latency of our networks (`grasp bench`: the fused kernels by default, or burn) against the identical
architectures in PyTorch (eager, eval mode) and onnxruntime (the same PyTorch net exported to ONNX).

For each network preset, `grasp bench --json` times ours and hands over the config JSON; this
script builds the same layers in PyTorch from that config (the structure of `src/models/*.rs`:
channels, strides, paddings, dilations, blocks, heads), checks that the parameter count equals
ours, folds the same batch norms that `GraspModel::fold` folds, and times one frame of batch 1 on a
seven-channel input (each net narrows to the channels it reads, as `GraspModel::forward_tensor`
does; GraspNet ends in the softmax that `GraspModel::forward` applies). Every side gets the same
thread count. `--train` times one training step instead, ours (`grasp bench --train`) against
PyTorch's on the same batch. See bench/README.md.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

# Channel layout of the standard input (src/preprocess/mod.rs `channel`).
R, DEPTH = 0, 3
INPUT_CHANNELS = 7
# Pause between the sides, so that one's idle-spinning worker threads (OpenMP's, onnxruntime's) have
# gone to sleep before the next is timed.
SETTLE_S = 0.5


# ----------------------------------------------------------------------------- building blocks
def conv(cin, cout, k, stride=1, padding=None, dilation=1, bias=False):
    """`ConvSpec::conv`: padding defaults to k / 2."""
    if padding is None:
        padding = k // 2
    return nn.Conv2d(cin, cout, k, stride=stride, padding=padding, dilation=dilation, bias=bias)


def fold_bn(conv_: nn.Conv2d, bn: nn.BatchNorm2d, lo=0, hi=None) -> nn.Conv2d:
    """Folds channels lo..hi of an eval-mode batch norm into a convolution (`fold_affine_into_conv`)."""
    hi = bn.num_features if hi is None else hi
    scale = bn.weight[lo:hi] / torch.sqrt(bn.running_var[lo:hi] + bn.eps)
    shift = bn.bias[lo:hi] - bn.running_mean[lo:hi] * scale
    out = nn.Conv2d(
        conv_.in_channels,
        conv_.out_channels,
        conv_.kernel_size,
        stride=conv_.stride,
        padding=conv_.padding,
        dilation=conv_.dilation,
        bias=True,
    )
    with torch.no_grad():
        out.weight.copy_(conv_.weight * scale.reshape(-1, 1, 1, 1))
        b = conv_.bias * scale + shift if conv_.bias is not None else shift
        out.bias.copy_(b)
    return out


class ConvBn(nn.Module):
    def __init__(self, cin, cout, k, stride=1, padding=None, dilation=1):
        super().__init__()
        self.conv = conv(cin, cout, k, stride, padding, dilation, bias=False)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, x):
        return self.conv(x) if self.bn is None else self.bn(self.conv(x))

    def fold(self):
        if self.bn is not None:
            self.conv = fold_bn(self.conv, self.bn)
            self.bn = None


def max_pool(k, s, p):
    return nn.MaxPool2d(k, stride=s, padding=p)


class PreActBlock(nn.Module):
    """blocks.rs `PreActBlock`: BN-ReLU-conv twice plus identity or 1x1 projection of the
    pre-activated input; conv1's batch norm folds."""

    def __init__(self, cin, cout, stride):
        super().__init__()
        self.bn1 = nn.BatchNorm2d(cin)
        self.conv1 = ConvBn(cin, cout, 3, stride)
        self.conv2 = conv(cout, cout, 3)
        self.shortcut = (
            conv(cin, cout, 1, stride, padding=0) if (stride != 1 or cin != cout) else None
        )

    def forward(self, x):
        a = F.relu(self.bn1(x))
        skip = self.shortcut(a) if self.shortcut is not None else x
        h = F.relu(self.conv1(a))
        return self.conv2(h) + skip

    def fold(self):
        self.conv1.fold()


class ResidualBlock(nn.Module):
    """blocks.rs `ResidualBlock` (torchvision layout, stride on the 3x3 of a bottleneck)."""

    def __init__(self, kind, cin, width, stride):
        super().__init__()
        expansion = 4 if kind == "bottleneck" else 1
        out = width * expansion
        if kind == "basic":
            convs = [ConvBn(cin, width, 3, stride), ConvBn(width, width, 3)]
        else:
            convs = [ConvBn(cin, width, 1), ConvBn(width, width, 3, stride), ConvBn(width, out, 1)]
        self.convs = nn.ModuleList(convs)
        self.downsample = (
            ConvBn(cin, out, 1, stride, padding=0) if (stride != 1 or cin != out) else None
        )

    def forward(self, x):
        skip = self.downsample(x) if self.downsample is not None else x
        h = x
        last = len(self.convs) - 1
        for i, c in enumerate(self.convs):
            h = c(h)
            if i < last:
                h = F.relu(h)
        return F.relu(h + skip)

    def fold(self):
        for c in self.convs:
            c.fold()
        if self.downsample is not None:
            self.downsample.fold()


class Backbone(nn.Module):
    """blocks.rs `Backbone`: stem 7x7/2 + BN, ReLU, max-pool 3/2, four stages, global mean."""

    def __init__(self, cfg, cin):
        super().__init__()
        expansion = 4 if cfg["block"] == "bottleneck" else 1
        self.stem = ConvBn(cin, cfg["stem"], 7, 2)
        self.pool = max_pool(3, 2, 1)
        blocks = []
        channels = cfg["stem"]
        for stage, (n, width) in enumerate(zip(cfg["layers"], cfg["widths"])):
            for i in range(n):
                stride = 2 if stage > 0 and i == 0 else 1
                blocks.append(ResidualBlock(cfg["block"], channels, width, stride))
                channels = width * expansion
        self.blocks = nn.Sequential(*blocks)
        self.features = cfg["widths"][3] * expansion

    def forward(self, x):
        h = self.pool(F.relu(self.stem(x)))
        h = self.blocks(h)
        return h.mean(dim=(2, 3))

    def fold(self):
        self.stem.fold()
        for b in self.blocks:
            b.fold()


class Fire(nn.Module):
    """blocks.rs `Fire`: 1x1 squeeze (bias), 1x1 and 3x3 expands (no bias), BN, ReLU."""

    def __init__(self, cin, out, squeeze_ratio):
        super().__init__()
        s = max(out // squeeze_ratio, 1)
        self.half = out // 2
        self.squeeze = conv(cin, s, 1, bias=True)
        self.expand1 = conv(s, self.half, 1)
        self.expand3 = conv(s, out - self.half, 3)
        self.bn = nn.BatchNorm2d(out)

    def forward(self, x):
        s = F.relu(self.squeeze(x))
        e = torch.cat([self.expand1(s), self.expand3(s)], 1)
        return F.relu(e if self.bn is None else self.bn(e))

    def fold(self):
        if self.bn is not None:
            self.expand1 = fold_bn(self.expand1, self.bn, 0, self.half)
            self.expand3 = fold_bn(self.expand3, self.bn, self.half, None)
            self.bn = None


def round_half_away(x: float) -> int:
    """Rust's f64::round (Python's round() rounds half to even)."""
    return int(math.floor(x + 0.5)) if x >= 0 else -int(math.floor(-x + 0.5))


# ----------------------------------------------------------------------------- the networks
class ResnetGrid(nn.Module):
    """resnet_grid.rs."""

    def __init__(self, c):
        super().__init__()
        self.stem = ConvBn(INPUT_CHANNELS, c["stem"], 7, 2)
        self.pool = max_pool(3, 2, 1)
        blocks = []
        channels = c["stem"]
        for stage in range(5):
            for i in range(c["blocks"][stage]):
                stride = 2 if stage > 0 and i == 0 else 1
                blocks.append(PreActBlock(channels, c["widths"][stage], stride))
                channels = c["widths"][stage]
        self.blocks = nn.Sequential(*blocks)
        side = (c["input_size"] + 6 - 7) // 2 + 1
        side = (side + 2 - 3) // 2 + 1
        for _ in range(4):
            side = (side + 2 - 3) // 2 + 1
        self.cells = c["grid"] ** 2
        self.final_bn = nn.BatchNorm2d(channels)
        self.confidence = nn.Linear(channels * side * side, self.cells)
        # `rectangles_from: flat` reads the flattened features too.
        self.rect_flat = c.get("rectangles_from", "pooled") == "flat"
        self.rectangles = nn.Linear(channels * side * side if self.rect_flat else channels,
                                    self.cells * 6)

    def forward(self, x):
        h = self.pool(F.relu(self.stem(x)))
        h = self.blocks(h)
        h = F.relu(self.final_bn(h))
        confidence = self.confidence(h.flatten(1))
        features = h.flatten(1) if self.rect_flat else h.mean(dim=(2, 3))
        rects = self.rectangles(features).reshape(x.shape[0], self.cells, 6)
        return confidence, rects

    def fold(self):
        self.stem.fold()
        for b in self.blocks:
            b.fold()


class ResnetUnimodal(nn.Module):
    """resnet_regress.rs `ResnetUnimodal` (RGD: red, green, depth; or RGB)."""

    def __init__(self, c):
        super().__init__()
        self.input = c["input"]
        self.backbone = Backbone(c["backbone"], 3)
        self.fc1 = nn.Linear(self.backbone.features, c["hidden"])
        self.dropout = nn.Dropout(c["dropout"])
        self.fc2 = nn.Linear(c["hidden"], 6)

    def forward(self, x):
        if self.input == "rgb":
            x = x[:, R : R + 3]
        else:
            x = torch.cat([x[:, R : R + 2], x[:, DEPTH : DEPTH + 1]], 1)
        h = F.relu(self.fc1(self.backbone(x)))
        return self.fc2(self.dropout(h))

    def fold(self):
        self.backbone.fold()


def l2_normalize(x):
    return x / x.pow(2).sum(1, keepdim=True).sqrt().clamp_min(1e-6)


class ResnetMultimodal(nn.Module):
    """resnet_regress.rs `ResnetMultimodal`."""

    def __init__(self, c):
        super().__init__()
        self.rgb = Backbone(c["backbone"], 3)
        self.depth = Backbone(c["backbone"], 3)
        f = self.rgb.features
        self.fc1 = nn.Linear(2 * f, c["hidden"][0])
        self.fc2 = nn.Linear(c["hidden"][0], c["hidden"][1])
        self.fc3 = nn.Linear(c["hidden"][1], 6)
        self.dropout = nn.Dropout(c["dropout"])

    def forward(self, x):
        rgb = x[:, R : R + 3]
        depth = x[:, DEPTH : DEPTH + 1].repeat(1, 3, 1, 1)
        f = torch.cat([l2_normalize(self.rgb(rgb)), l2_normalize(self.depth(depth))], 1)
        h = self.dropout(F.relu(self.fc1(f)))
        h = self.dropout(F.relu(self.fc2(h)))
        return self.fc3(h)

    def fold(self):
        self.rgb.fold()
        self.depth.fold()


class DenseFire(nn.Module):
    """graspnet.rs `DenseFire`."""

    def __init__(self, cin, depth, out, squeeze_ratio, dilation, dropout):
        super().__init__()
        half = depth // 2
        self.fire1 = Fire(cin, half, squeeze_ratio)
        self.fire2 = Fire(half, half, squeeze_ratio)
        self.compress = conv(
            cin + 3 * half, out, 3, padding=dilation, dilation=dilation, bias=True
        )
        self.dropout = nn.Dropout(dropout)
        self.out_channels = out

    def forward(self, h):
        x1 = self.fire1(h)
        x2 = self.fire2(x1)
        g = torch.cat([h, x1, x2, x1 + x2], 1)
        return self.dropout(F.relu(self.compress(g)))

    def fold(self):
        self.fire1.fold()
        self.fire2.fold()


def crop_to(x, h, w):
    xh, xw = x.shape[2], x.shape[3]
    ch, cw = min(h, xh), min(w, xw)
    t, l = (xh - ch) // 2, (xw - cw) // 2
    return x[:, :, t : t + ch, l : l + cw]


def fuse(a, b):
    h, w = min(a.shape[2], b.shape[2]), min(a.shape[3], b.shape[3])
    return crop_to(a, h, w) + crop_to(b, h, w)


class GraspNet(nn.Module):
    """graspnet.rs `GraspNet`, plus the class-1 softmax of `GraspModel::forward`."""

    def __init__(self, c):
        super().__init__()
        self.conv1 = ConvBn(4, c["conv1"], 7, 2)
        self.pool1 = max_pool(3, 2, 1)
        self.pool2 = max_pool(2, 2, 0)
        ddf = []
        channels = c["conv1"]
        for depth in c["depths"]:
            out = max(round_half_away(c["alpha"] * depth), 1)
            ddf.append(
                DenseFire(channels, depth, out, c["squeeze_ratio"], c["dilation"], c["dropout"])
            )
            channels = out
        self.ddf = nn.ModuleList(ddf)
        self.score1 = conv(ddf[0].out_channels, 2, 1, padding=0, bias=True)
        self.score2 = conv(ddf[1].out_channels, 2, 1, padding=0, bias=True)
        self.score4 = conv(ddf[3].out_channels, 2, 1, padding=0, bias=True)
        self.up4 = nn.ConvTranspose2d(2, 2, 4, stride=2, padding=1)
        self.up2 = nn.ConvTranspose2d(2, 2, 4, stride=2, padding=1)
        self.up1 = nn.ConvTranspose2d(2, 2, 8, stride=4, padding=2)
        # Training takes the logits (`GraspModel::forward_tensor`), inference the class-1 softmax.
        self.logits = False

    def forward(self, x):
        x = x[:, R : R + 4]
        n, m = x.shape[2], x.shape[3]
        h = self.pool1(F.relu(self.conv1(x)))
        d1 = self.ddf[0](h)
        d2 = self.ddf[1](self.pool2(d1))
        d3 = self.ddf[2](self.pool2(d2))
        d4 = self.ddf[3](d3)
        s = self.up4(self.score4(d4))
        s = self.up2(fuse(s, self.score2(d2)))
        s = self.up1(fuse(s, self.score1(d1)))
        logits = crop_to(s, n, m)
        return logits if self.logits else torch.softmax(logits, 1)[:, 1:2]

    def fold(self):
        self.conv1.fold()
        for d in self.ddf:
            d.fold()


NETWORKS = {
    "resnet_grid": ResnetGrid,
    "resnet_unimodal": ResnetUnimodal,
    "resnet_multimodal": ResnetMultimodal,
    "graspnet": GraspNet,
}


def build(config: dict) -> nn.Module:
    return NETWORKS[config["kind"]](config)


def burn_param_count(model: nn.Module) -> int:
    """What burn's `num_params` counts: parameters plus batch norms' running mean and variance."""
    n = sum(p.numel() for p in model.parameters())
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            n += m.running_mean.numel() + m.running_var.numel()
    return n


def count_macs(model: nn.Module, x: torch.Tensor) -> int:
    """Multiply-accumulates of one forward pass in convolutions, transposed convolutions and linear
    layers (the rest is small next to them)."""
    total = [0]

    def hook(m, inp, out):
        if isinstance(m, nn.Conv2d):
            k = m.in_channels // m.groups * m.kernel_size[0] * m.kernel_size[1]
            total[0] += out.numel() * k
        elif isinstance(m, nn.ConvTranspose2d):
            k = m.out_channels // m.groups * m.kernel_size[0] * m.kernel_size[1]
            total[0] += inp[0].numel() * k
        elif isinstance(m, nn.Linear):
            total[0] += out.numel() * m.in_features

    handles = [m.register_forward_hook(hook) for m in model.modules()
               if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear))]
    with torch.inference_mode():
        model(x)
    for h in handles:
        h.remove()
    return total[0]


def randomise_bn(model: nn.Module, gen: torch.Generator):
    """Non-trivial batch-norm statistics, so folding does real work (as trained weights would)."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                c = m.num_features
                m.weight.uniform_(0.5, 1.5, generator=gen)
                m.bias.uniform_(-0.1, 0.1, generator=gen)
                m.running_mean.uniform_(-0.1, 0.1, generator=gen)
                m.running_var.uniform_(0.5, 1.5, generator=gen)
                assert m.running_var.numel() == c


# ----------------------------------------------------------------------------- timing
def summarise(samples_ms):
    s = sorted(samples_ms)
    q = lambda p: float(np.quantile(s, p))  # linear interpolation, as `grasp bench`
    return {
        "median_ms": q(0.5),
        "p10_ms": q(0.1),
        "p90_ms": q(0.9),
        "mean_ms": statistics.fmean(s),
        "min_ms": s[0],
        "runs": len(s),
    }


def time_samples(fn, warmup, runs, max_seconds, warmup_seconds=0.0):
    """`runs` timed calls of `fn` after `warmup` untimed ones that go on for `warmup_seconds`
    at least (as `grasp bench --warmup-seconds` does on our side)."""
    warming, done = time.perf_counter(), 0
    while done < warmup or time.perf_counter() - warming < warmup_seconds:
        fn()
        done += 1
    samples = []
    start = time.perf_counter()
    for _ in range(max(runs, 1)):
        t = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t) * 1e3)
        if max_seconds > 0 and len(samples) >= 3 and time.perf_counter() - start >= max_seconds:
            break
    return samples


def export_onnx(model, x, path):
    """Exports with the TorchScript exporter where this torch has it, else the dynamo one."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            torch.onnx.export(
                model, (x,), path, opset_version=17, do_constant_folding=True, dynamo=False
            )
        except TypeError:
            torch.onnx.export(model, (x,), path, opset_version=17, do_constant_folding=True)


class PythonSide:
    """One network in PyTorch (folded, eval) and its ONNX export in an onnxruntime session."""

    def __init__(self, config, threads, seed, onnx_dir):
        torch.manual_seed(seed)
        gen = torch.Generator().manual_seed(seed)
        model = build(config)
        randomise_bn(model, gen)
        model.eval()
        self.parameters = burn_param_count(model)
        self.parameters_torch = sum(p.numel() for p in model.parameters())
        model.fold()
        self.parameters_folded = burn_param_count(model)
        self.model = model
        side = config["input_size"]
        self.x = torch.rand(1, INPUT_CHANNELS, side, side, generator=gen) * 2 - 1
        self.macs = count_macs(model, self.x)
        torch.set_num_threads(threads)
        onnx_path = Path(onnx_dir) / f"{config['kind']}_{side}_{self.parameters}.onnx"
        with torch.no_grad():
            export_onnx(model, self.x, str(onnx_path))
        self.onnx_bytes = onnx_path.stat().st_size
        self.onnx_path = onnx_path
        self.threads = threads
        self.sess = None
        self.open_ort()
        # The exported graph computes what PyTorch does.
        with torch.inference_mode():
            ref = self.model(self.x)
        ref = ref if isinstance(ref, tuple) else (ref,)
        got = self.run_ort()
        self.max_abs_diff = max(float(np.max(np.abs(g - r.numpy()))) for g, r in zip(got, ref))
        self.close_ort()

    def open_ort(self):
        """An onnxruntime session on `threads` intra-op threads. Sessions are opened only for their
        own timing and closed after it: onnxruntime's pool spins while idle and would slow the others."""
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = self.threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.sess = ort.InferenceSession(
            str(self.onnx_path), so, providers=["CPUExecutionProvider"]
        )
        self.name = self.sess.get_inputs()[0].name
        self.xn = self.x.numpy()

    def close_ort(self):
        self.sess = None

    def run_torch(self):
        with torch.inference_mode():
            return self.model(self.x)

    def run_ort(self):
        return self.sess.run(None, {self.name: self.xn})


def run_grasp(grasp, kind, preset, threads, warmup, runs, max_seconds, backend,
              warmup_seconds=0.0):
    cmd = [
        grasp, "bench", "--model", kind, "--preset", preset, "--backend", backend,
        "--threads", str(threads), "--warmup", str(warmup), "--runs", str(runs),
        "--warmup-seconds", str(warmup_seconds),
        "--max-seconds", str(max_seconds), "--json",
    ]
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads), RUST_LOG="warn")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    (row,) = json.loads(out)
    return row


# ----------------------------------------------------------------------------- training (--train)
def train_loss(out, t):
    """src/train/loss.rs `loss`, ported: grid Euclidean losses, regression MSE against the closest
    of the truths, GraspNet's two-class cross-entropy."""
    if "t_confidence" in t:
        conf, rects = out
        conf_loss = (conf - t["t_confidence"]).pow(2).sum(1).mean()
        rect_loss = ((rects - t["t_rects"]) * t["t_mask"]).pow(2).sum((1, 2)).mean()
        return conf_loss + rect_loss
    if "t_values" in t:
        v, tv = out, t["t_values"]
        if tv.shape[1] == 1:
            return (v - tv[:, 0]).pow(2).mean()
        return (v.unsqueeze(1) - tv).pow(2).mean(2).min(1).values.mean()
    return -(F.log_softmax(out, 1) * t["t_onehot"]).sum(1).mean()


def load_dump(row):
    """The arrays `grasp bench --train --dump` wrote: the batch, its targets, our outputs at init."""
    return {d["name"]: torch.from_numpy(np.fromfile(d["path"], dtype="<f4").reshape(d["shape"]))
            for d in row["dump"]}


class TrainSide:
    """One network in PyTorch in training mode with the optimiser of `grasp train` (the row's
    `train` settings): SGD, Nesterov momentum, weight decay on every parameter, each gradient
    tensor clipped to its own norm (burn's `GradientClipping::Norm`)."""

    def __init__(self, row, threads, seed):
        torch.manual_seed(seed)
        torch.set_num_threads(threads)
        model = build(row["config"])
        if isinstance(model, GraspNet):
            model.logits = True
        model.train()
        self.model = model
        self.parameters = burn_param_count(model)
        self.parameters_torch = sum(p.numel() for p in model.parameters())
        arrays = load_dump(row)
        self.x = arrays["input"]
        self.targets = {k: v for k, v in arrays.items() if k.startswith("t_")}
        ours_out = ([arrays["out_confidence"], arrays["out_rects"]] if "out_confidence" in arrays
                    else arrays.get("out_values", arrays.get("out_logits")))
        # The ported loss on our own outputs: it must give our loss.
        self.loss_on_ours = float(train_loss(ours_out, self.targets))
        cfg = row["train"]
        self.lr = row["learning_rate"]
        self.clip = cfg.get("gradient_clip_norm")
        self.params = [p for p in model.parameters()]
        self.opt = torch.optim.SGD(
            self.params, lr=self.lr, momentum=cfg["momentum"], dampening=0.0,
            nesterov=cfg["nesterov"] and cfg["momentum"] > 0, weight_decay=cfg["weight_decay"],
        )
        with torch.no_grad():
            self.initial_loss = float(train_loss(model(self.x), self.targets))
        self.macs = count_macs(model, self.x)
        model.train()
        self.last_loss = float("nan")

    def step(self):
        self.opt.zero_grad(set_to_none=True)
        loss = train_loss(self.model(self.x), self.targets)
        self.last_loss = loss.item()  # ours reads the loss before the update too
        loss.backward()
        if self.clip is not None:
            grads = [p.grad for p in self.params if p.grad is not None]
            norms = torch._foreach_norm(grads)
            tiny = torch.finfo(torch.float32).tiny  # burn adds the smallest positive float
            scales = [torch.clamp(self.clip / (n + tiny), max=1.0) for n in norms]
            torch._foreach_mul_(grads, scales)
        self.opt.step()


def run_grasp_train(a, kind, preset, per_round, budget, dump_dir, pipeline):
    cmd = [
        a.grasp, "bench", "--train", "--model", kind, "--preset", preset,
        "--threads", str(a.threads), "--warmup", str(a.warmup), "--runs", str(per_round),
        "--warmup-seconds", str(a.warmup_seconds), "--max-seconds", str(budget),
        "--batch-size", str(a.batch_size), "--seed", str(a.seed), "--json",
    ]
    if a.input_size:
        cmd += ["--input-size", str(a.input_size)]
    if a.recipe:
        cmd += ["--recipe", a.recipe]
    if dump_dir:
        cmd += ["--dump", dump_dir]
    if pipeline:
        cmd += ["--pipeline"]
    env = dict(os.environ, RAYON_NUM_THREADS=str(a.threads), RUST_LOG="warn")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    (row,) = json.loads(out)
    return row


def measure_train(a, kind, preset):
    """One training step, ours (`grasp bench --train`) and PyTorch's, in `a.rounds` interleaved
    rounds; the first of ours also dumps the batch both train on and times the data pipeline."""
    per_round = max(1, math.ceil(a.runs / a.rounds))
    budget = a.max_seconds / a.rounds if a.max_seconds > 0 else 0.0
    dump_dir = tempfile.mkdtemp(prefix="grasp-train-bench-")
    ours_samples, torch_samples = [], []
    first = side = None
    for r in range(a.rounds):
        row = run_grasp_train(a, kind, preset, per_round, budget,
                              dump_dir if r == 0 else None, r == 0)
        ours_samples += row["samples_ms"]
        if first is None:
            first = row
            side = TrainSide(row, a.threads, a.seed)
        time.sleep(SETTLE_S)
        torch_samples += time_samples(side.step, a.warmup, per_round, budget, a.warmup_seconds)
        time.sleep(SETTLE_S)
    return first, side, summarise(ours_samples), summarise(torch_samples)


def main_train(a, info):
    rows, failures = [], 0
    for preset in a.presets.split(","):
        for kind in a.models.split(","):
            ours, side, ours_s, torch_s = measure_train(a, kind, preset)
            match = side.parameters == ours["parameters"]
            # The port of the loss, on our outputs at initialisation, against our loss.
            loss_rel = abs(side.loss_on_ours - ours["initial_loss"]) / max(
                abs(ours["initial_loss"]), 1e-12)
            loss_ok = loss_rel < 1e-4
            failures += (not match) + (not loss_ok)
            pipe = ours.get("pipeline") or {}
            row = {
                "model": kind, "preset": preset, "input_size": ours["input_size"],
                "batch_size": ours["batch_size"], "threads": ours["threads"],
                "parameters_ours": ours["parameters"], "parameters_python": side.parameters,
                "parameters_torch_nn": side.parameters_torch, "parameters_match": match,
                "recipe": ours["recipe"], "learning_rate": ours["learning_rate"],
                "train": {k: ours["train"][k] for k in (
                    "momentum", "nesterov", "weight_decay", "gradient_clip_norm",
                    "regression_truths")},
                "loss_ours_initial": ours["initial_loss"],
                "loss_port_on_our_outputs": side.loss_on_ours,
                "loss_port_rel_err": loss_rel, "loss_port_ok": loss_ok,
                "loss_torch_initial": side.initial_loss,
                "loss_ours_after": ours["final_loss"], "loss_torch_after": side.last_loss,
                "ours": ours_s, "torch": torch_s,
                "ours_over_torch": ours_s["median_ms"] / torch_s["median_ms"],
                "ours_over_torch_min": ours_s["min_ms"] / torch_s["min_ms"],
                "gmacs_forward": side.macs / 1e9,
                "pipeline_batch_ms": (pipe.get("batch") or {}).get("median_ms"),
                "pipeline_prepare_frame_ms": pipe.get("prepare_frame_ms"),
                "pipeline": pipe or None,
                "config": ours["config"],
            }
            for k in ("ours", "torch"):
                # forward + backward (input and weight gradients): about 3x the forward's work
                row[k]["gflops_per_s"] = 3 * 2 * side.macs / 1e9 / (row[k]["median_ms"] / 1e3)
            rows.append(row)
            if not a.json:
                print_train_row(row, first=len(rows) == 1)
    info["loadavg_after"] = os.getloadavg()
    result = {"mode": "train", "conditions": info, "rows": rows}
    return emit(result, a, failures, "check(s) failed (parameter count or loss port)")


def print_train_row(r, first):
    if first:
        print(f"{'network/preset':<26} {'size':>4} {'ours ms':>9} {'torch ms':>9} "
              f"{'ours/torch':>10} {'min ratio':>9} {'pipeline ms':>11} {'loss ours':>9} "
              f"{'torch':>8} {'port err':>9} params")
    name = f"{r['model']}/{r['preset']}"
    pipe = r["pipeline_batch_ms"]
    print(f"{name:<26} {r['input_size']:>4} {r['ours']['median_ms']:>9.1f} "
          f"{r['torch']['median_ms']:>9.1f} {r['ours_over_torch']:>10.2f} "
          f"{r['ours_over_torch_min']:>9.2f} {pipe if pipe is not None else float('nan'):>11.2f} "
          f"{r['loss_ours_initial']:>9.4f} {r['loss_torch_initial']:>8.4f} "
          f"{r['loss_port_rel_err']:>9.1e} {'yes' if r['parameters_match'] else 'NO'}")
    sys.stdout.flush()


def measure(a, kind, preset, onnx_dir):
    """Times the three sides in `a.rounds` interleaved rounds (ours, torch, ort, ours, ...), so a
    change in the machine's load hits all three alike; each round warms up again."""
    per_round = max(1, math.ceil(a.runs / a.rounds))
    budget = a.max_seconds / a.rounds if a.max_seconds > 0 else 0.0
    ours_samples, torch_samples, ort_samples = [], [], []
    ours = py = None
    for _ in range(a.rounds):
        ours = run_grasp(a.grasp, kind, preset, a.threads, a.warmup, per_round, budget,
                         a.ours_backend, a.warmup_seconds)
        ours_samples += ours["samples_ms"]
        if py is None:
            py = PythonSide(ours["config"], a.threads, a.seed, onnx_dir)
        time.sleep(SETTLE_S)
        torch_samples += time_samples(py.run_torch, a.warmup, per_round, budget,
                                      a.warmup_seconds)
        time.sleep(SETTLE_S)
        py.open_ort()
        ort_samples += time_samples(py.run_ort, a.warmup, per_round, budget, a.warmup_seconds)
        py.close_ort()
        time.sleep(SETTLE_S)
    return ours, py, summarise(ours_samples), summarise(torch_samples), summarise(ort_samples)


def layer_specs(model: nn.Module, x: torch.Tensor):
    """Each convolution, transposed convolution and max-pool of one forward pass, in order, with
    its input shape: [(name, module, input, spec)]."""
    found = []

    def hook(name):
        def f(m, inp, out):
            i = inp[0]
            spec = {"h": i.shape[2], "w": i.shape[3], "cin": i.shape[1]}
            if isinstance(m, nn.MaxPool2d):
                spec.update(op="max_pool", k=m.kernel_size, stride=m.stride, pad=m.padding)
            else:
                spec.update(
                    op="conv" if isinstance(m, nn.Conv2d) else "conv_transpose",
                    cout=m.out_channels, k=m.kernel_size[0], stride=m.stride[0],
                    pad=m.padding[0], dil=m.dilation[0], bias=m.bias is not None,
                )
            found.append((name, m, i.clone(), spec))
        return f

    handles = [m.register_forward_hook(hook(n)) for n, m in model.named_modules()
               if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.MaxPool2d))]
    with torch.inference_mode():
        model(x)
    for h in handles:
        h.remove()
    return found


def profile_layers(a):
    """`--layers KIND/PRESET`: ours (examples/layer_latency on burn-flex) and PyTorch per layer,
    against each whole forward pass."""
    kind, preset = a.layers.split("/")
    ours_row = run_grasp(a.grasp, kind, preset, a.threads, a.warmup, a.runs, a.max_seconds,
                         "flex")
    side = PythonSide(ours_row["config"], a.threads, a.seed, tempfile.mkdtemp())
    whole_torch = summarise(time_samples(side.run_torch, a.warmup, a.runs, a.max_seconds))
    layers = layer_specs(side.model, side.x)
    spec_path = Path(tempfile.mkdtemp()) / "layers.json"
    spec_path.write_text(json.dumps([l[3] for l in layers]))
    out = subprocess.run([a.layer_bin, str(spec_path), str(a.threads), str(max(a.runs, 5))],
                         check=True, capture_output=True, text=True).stdout
    ours_ms = json.loads(out)
    rows = []
    with torch.inference_mode():
        for (name, m, i, spec), ms in zip(layers, ours_ms):
            t = summarise(time_samples(lambda: m(i), 2, max(a.runs, 5), 0))["median_ms"]
            if spec["op"] == "max_pool":
                macs = 0
            elif spec["op"] == "conv":
                oh = (spec["h"] + 2 * spec["pad"] - spec["dil"] * (spec["k"] - 1) - 1) // spec["stride"] + 1
                macs = spec["cout"] * oh * oh * spec["cin"] * spec["k"] ** 2
            else:
                macs = spec["h"] * spec["w"] * spec["cin"] * spec["cout"] * spec["k"] ** 2
            rows.append({"layer": name, **spec, "ours_ms": ms, "torch_ms": t, "mmacs": macs / 1e6})
    total_ours = sum(r["ours_ms"] for r in rows)
    total_torch = sum(r["torch_ms"] for r in rows)
    result = {
        "network": a.layers, "threads": a.threads,
        "whole_ours_ms": ours_row["median_ms"], "whole_torch_ms": whole_torch["median_ms"],
        "layers_ours_ms": total_ours, "layers_torch_ms": total_torch, "layers": rows,
    }
    if a.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{a.layers}: whole forward ours {ours_row['median_ms']:.1f} ms, torch "
              f"{whole_torch['median_ms']:.1f} ms; sum of its conv/pool layers alone: ours "
              f"{total_ours:.1f} ms, torch {total_torch:.1f} ms")
        print(f"{'layer':<28} {'op':<14} {'in':>14} {'out':>5} {'k/s/p/d':>9} {'MMAC':>7} "
              f"{'ours ms':>8} {'torch ms':>8} {'ours/torch':>10} {'ours GF/s':>9}")
        for r in sorted(rows, key=lambda r: -r["ours_ms"])[: a.top]:
            shape = f"{r['cin']}x{r['h']}x{r['w']}"
            ksp = f"{r['k']}/{r['stride']}/{r['pad']}/{r.get('dil', 1)}"
            gf = 2 * r["mmacs"] / 1e3 / (r["ours_ms"] / 1e3) if r["mmacs"] else 0.0
            print(f"{r['layer']:<28} {r['op']:<14} {shape:>14} {r.get('cout', r['cin']):>5} "
                  f"{ksp:>9} {r['mmacs']:>7.1f} {r['ours_ms']:>8.2f} {r['torch_ms']:>8.2f} "
                  f"{r['ours_ms'] / max(r['torch_ms'], 1e-9):>10.1f} {gf:>9.1f}")
    if a.out:
        write_json(a.out, result)
    return 0


def write_json(path, data):
    """Atomically, as every file the tools write: a reader never sees half a file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(data, indent=2))
    os.replace(tmp, path)


def emit(result, a, failures, failure_text):
    """Prints the result (JSON, or its conditions after the table), writes `--out`, and gives the
    exit status: 1 when `failures` checks failed."""
    if a.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"conditions: {json.dumps(result['conditions'])}")
    if a.out:
        write_json(a.out, result)
    if failures:
        print(f"error: {failures} {failure_text}", file=sys.stderr)
        return 1
    return 0


def conditions(onnx=True):
    info = {"python": platform.python_version(), "torch": torch.__version__,
            "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    try:
        if onnx:
            import onnxruntime

            info["onnxruntime"] = onnxruntime.__version__
    except ImportError:
        pass
    info["cpus"] = os.cpu_count()
    try:
        flags = Path("/proc/cpuinfo").read_text().split("flags")[1].split("\n")[0]
        info["avx512f"] = "avx512f" in flags.split()
        model = [l for l in Path("/proc/cpuinfo").read_text().splitlines() if "model name" in l]
        info["cpu"] = model[0].split(":", 1)[1].strip() if model else "?"
    except (OSError, IndexError):
        pass
    info["loadavg_before"] = os.getloadavg()
    return info


def main(argv=None):
    here = Path(__file__).resolve().parent
    default_grasp = os.environ.get(
        "GRASP_BIN",
        str(Path(os.environ.get("CARGO_TARGET_DIR", here.parent / "target")) / "debug" / "grasp"),
    )
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default="resnet_grid,resnet_unimodal,resnet_multimodal,graspnet")
    ap.add_argument("--presets", default="small,full")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--warmup-seconds", type=float, default=0.5,
                    help="every side's untimed runs go on this long at least, each round (a "
                         "fresh process runs its first ~0.1 s up to 2x slower on this machine)")
    ap.add_argument("--runs", type=int, default=21, help="timed runs per side and network")
    ap.add_argument("--rounds", type=int, default=3,
                    help="interleave the sides in this many rounds (runs split between them)")
    ap.add_argument(
        "--max-seconds", type=float, default=0.0,
        help="stop one side's timed runs of one net after this long (3 runs at least)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--grasp", default=default_grasp, help="the grasp binary (env GRASP_BIN)")
    ap.add_argument("--ours-backend", default="fused", choices=["fused", "flex", "ndarray"],
                    help="ours: the fused kernels (default, what the node runs) or burn's flex/ndarray")
    ap.add_argument("--onnx-dir", default=None, help="keep the exported .onnx files here")
    ap.add_argument("--json", action="store_true", help="print JSON instead of the table")
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument(
        "--check-only", action="store_true",
        help="only build each net and check its parameter count against ours (no timing)",
    )
    ap.add_argument(
        "--layers", metavar="KIND/PRESET",
        help="instead: time each conv/pool layer of one net, ours (examples/layer_latency) and torch",
    )
    ap.add_argument("--layer-bin", default=os.environ.get(
        "GRASP_LAYER_BIN",
        str(Path(default_grasp).parent / "examples" / "layer_latency")),
        help="the layer_latency example binary (env GRASP_LAYER_BIN)")
    ap.add_argument("--top", type=int, default=15, help="layers listed with --layers")
    ap.add_argument("--train", action="store_true",
                    help="instead: one training step (forward in training mode, loss, backward, "
                         "SGD update), ours against PyTorch eager")
    ap.add_argument("--batch-size", type=int, default=8, help="--train: images per batch")
    ap.add_argument("--input-size", type=int, default=0,
                    help="--train: the networks' input side (0: each preset's)")
    ap.add_argument("--recipe", default=str(here.parent / "weights" / "recipes"),
                    help="--train: training settings: a training config, or a folder of "
                         "<model>.stage1.json ('' for the first paper's)")
    a = ap.parse_args(argv)
    if a.layers:
        return profile_layers(a)
    if a.train:
        info = conditions(onnx=False)
        info["threads"] = a.threads
        info["command"] = " ".join(sys.argv)
        return main_train(a, info)

    onnx_dir = a.onnx_dir or tempfile.mkdtemp(prefix="grasp-bench-onnx-")
    Path(onnx_dir).mkdir(parents=True, exist_ok=True)
    info = conditions()
    info["threads"] = a.threads
    rows = []
    failures = 0
    for preset in a.presets.split(","):
        for kind in a.models.split(","):
            if a.check_only:
                ours = run_grasp(a.grasp, kind, preset, a.threads, 0, 1, 0.0, a.ours_backend)
                m = build(ours["config"])
                py = {"parameters": burn_param_count(m),
                      "parameters_torch": sum(p.numel() for p in m.parameters())}
                m.fold()
                py["parameters_folded"] = burn_param_count(m)
            else:
                ours, side, ours_s, torch_s, ort_s = measure(a, kind, preset, onnx_dir)
                py = {"parameters": side.parameters, "parameters_torch": side.parameters_torch,
                      "parameters_folded": side.parameters_folded, "gmacs": side.macs / 1e9}
            match = (py["parameters"] == ours["parameters"]
                     and py["parameters_folded"] == ours["parameters_folded"])
            failures += not match
            row = {
                "model": kind,
                "preset": preset,
                "input_size": ours["input_size"],
                "parameters_ours": ours["parameters"],
                "parameters_python": py["parameters"],
                "parameters_torch_nn": py["parameters_torch"],
                "parameters_folded_ours": ours["parameters_folded"],
                "parameters_folded_python": py["parameters_folded"],
                "parameters_match": match,
                "ours_backend": ours["backend"],
                "threads": ours["threads"],
            }
            if not a.check_only:
                row["ours"] = ours_s
                row["torch"] = torch_s
                row["ort"] = ort_s
                row["ours_over_ort"] = ours_s["median_ms"] / ort_s["median_ms"]
                row["ours_over_torch"] = ours_s["median_ms"] / torch_s["median_ms"]
                row["ort_vs_torch_max_abs_diff"] = side.max_abs_diff
                row["onnx_bytes"] = side.onnx_bytes
                row["gmacs"] = side.macs / 1e9
                for k in ("ours", "torch", "ort"):
                    row[k]["gflops_per_s"] = 2 * side.macs / 1e9 / (row[k]["median_ms"] / 1e3)
            rows.append(row)
            if not a.json:
                print_row(row, a.check_only, first=len(rows) == 1)
    info["loadavg_after"] = os.getloadavg()
    if not a.json and not a.check_only:
        print("\nfastest run (min ms), the least disturbed by other load:")
        print(f"{'network/preset':<26} {'ours':>9} {'torch':>9} {'ort':>8} {'ours/ort':>8}")
        for r in rows:
            print(f"{r['model'] + '/' + r['preset']:<26} {r['ours']['min_ms']:>9.1f} "
                  f"{r['torch']['min_ms']:>9.1f} {r['ort']['min_ms']:>8.1f} "
                  f"{r['ours']['min_ms'] / r['ort']['min_ms']:>8.2f}")
    result = {"conditions": info, "rows": rows}
    return emit(result, a, failures, "network(s) differ in parameter count from ours")


def print_row(r, check_only, first):
    if first:
        if check_only:
            print(f"{'network/preset':<26} {'params ours':>12} {'params torch':>12} match")
        else:
            print(f"{'network/preset':<26} {'ours ms':>13} {'torch ms':>9} {'ort ms':>8} "
                  f"{'ours/ort':>8} {'ours/torch':>10} {'GMAC':>6} {'params':>10} match")
        sys.stdout.flush()
    name = f"{r['model']}/{r['preset']}"
    if check_only:
        print(f"{name:<26} {r['parameters_ours']:>12} {r['parameters_python']:>12} "
              f"{'yes' if r['parameters_match'] else 'NO'}")
    else:
        print(f"{name:<26} {r['ours']['median_ms']:>13.1f} {r['torch']['median_ms']:>9.1f} "
              f"{r['ort']['median_ms']:>8.1f} {r['ours_over_ort']:>8.2f} "
              f"{r['ours_over_torch']:>10.2f} {r['gmacs']:>6.2f} {r['parameters_ours']:>10} "
              f"{'yes' if r['parameters_match'] else 'NO'}")
    sys.stdout.flush()


if __name__ == "__main__":
    sys.exit(main())
