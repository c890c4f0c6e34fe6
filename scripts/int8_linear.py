"""The one-pixel layers conv6-8 of final-s2 (matrix products of [n, 512] -> 128 -> 128 -> 128
with ReLU, as the detector runs them after conv5) in f32 against libtorch's int8 linear layers
(quantized::linear_relu, weights packed once at 63 levels per output channel), at the
detector's batch sizes: microseconds per pass, the 10th percentile of 300 calls.
Usage: "$GRASP_PYTHON" scripts/int8_linear.py [THREADS]"""
import sys
import time

import torch

torch.backends.quantized.engine = "fbgemm"
torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
torch.manual_seed(0)
SHAPES = [(512, 128), (128, 128), (128, 128)]
WEIGHTS = [(torch.randn(o, i) * 0.05, torch.randn(o) * 0.1) for i, o in SHAPES]


def packed(w, b):
    scales = (w.abs().amax(dim=1) / 63).double()
    q = torch.quantize_per_channel(w, scales, torch.zeros(w.shape[0], dtype=torch.long), 0, torch.qint8)
    return torch.ops.quantized.linear_prepack(q, b)


PACKED = [packed(w, b) for w, b in WEIGHTS]


def f32(x):
    for w, b in WEIGHTS:
        x = torch.nn.functional.linear(x, w, b).relu_()
    return x


def int8(qx):
    for p in PACKED:
        qx = torch.ops.quantized.linear_relu(qx, p, 0.05, 0)
    return qx.dequantize()


def us(fn, arg, calls=300):
    times = []
    for _ in range(calls):
        t = time.perf_counter()
        fn(arg)
        times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 10] * 1e6


with torch.no_grad():
    for n in [5, 24, 48, 192]:
        x = torch.rand(n, 512)
        qx = torch.quantize_per_tensor(x, 1 / 255, 0, torch.quint8)
        print(f"{n:4d} patches, {torch.get_num_threads()} thread(s): f32 {us(f32, x):7.1f} us, int8 {us(int8, qx):7.1f} us")
