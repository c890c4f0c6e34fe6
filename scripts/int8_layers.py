"""Per-layer cost of final-s2 in f32 and in int8 (fbgemm), and whether splitting a small pass
across two threads beats two torch threads on the whole pass: random weights of the shipped
shapes, the ops the detector runs (conv + ReLU; quantized::conv2d_relu at 63 weight levels).
Prints microseconds per patch. Usage: "$GRASP_PYTHON" scripts/int8_layers.py [THREADS]"""
import sys
import threading
import time

import torch

torch.backends.quantized.engine = "fbgemm"
torch.manual_seed(0)
PLAN = [(3, 32, 1, 0)] + [(32, 64, 2, 1), (64, 64, 2, 1), (64, 64, 2, 1), (64, 128, 2, 1), (128, 128, 2, 1), (128, 128, 2, 1), (128, 128, 2, 1)]
WEIGHTS = [(torch.randn(o, i, 3, 3) * (2 / (9 * i)) ** 0.5, torch.randn(o) * 0.1) for i, o, _, _ in PLAN]


def timed_ms(fn, seconds=0.7):
    for _ in range(3):
        fn()
    t, k = time.perf_counter(), 0
    while time.perf_counter() - t < seconds:
        fn()
        k += 1
    return (time.perf_counter() - t) / k * 1e3


def packed(w, b, s, p):
    scales = (w.abs().amax(dim=(1, 2, 3)) / 63).double()
    q = torch.quantize_per_channel(w, scales, torch.zeros(w.shape[0], dtype=torch.long), 0, torch.qint8)
    return torch.ops.quantized.conv2d_prepack(q, b, [s, s], [p, p], [1, 1], 1)


def layers(threads):
    torch.set_num_threads(threads)
    for n in [16, 24, 48, 128, 384]:
        acts = [torch.rand(n, 3, 24, 24).contiguous(memory_format=torch.channels_last)]
        with torch.no_grad():
            for (w, b), (_, _, s, p) in zip(WEIGHTS, PLAN):
                acts.append(torch.nn.functional.conv2d(acts[-1], w, b, s, p).relu_())
        row = []
        for k, ((w, b), (_, _, s, p)) in enumerate(zip(WEIGHTS, PLAN)):
            x = acts[k]
            f32 = timed_ms(lambda: torch.nn.functional.conv2d(x, w, b, s, p).relu_())
            qx = torch.quantize_per_tensor(x, float(x.max()) / 255 if k else 1 / 255, 0, torch.quint8)
            pk, out_scale = packed(w, b, s, p), float(acts[k + 1].max()) / 255
            int8 = timed_ms(lambda: torch.ops.quantized.conv2d_relu(qx, pk, out_scale, 0))
            row.append(f"conv{k + 1} {f32 * 1e3 / n:.1f}/{int8 * 1e3 / n:.1f}")
        print(f"{n:>4} patches, {threads} thread(s), us per patch f32/int8: " + "  ".join(row))


def split():
    """conv2-5 in int8 on a whole pass with two torch threads, against half a pass on one
    thread, and against the two halves on two Python threads with one torch thread each."""
    pks = [packed(w, b, s, p) for (w, b), (_, _, s, p) in list(zip(WEIGHTS, PLAN))[1:5]]

    def net(q):
        for pk in pks:
            q = torch.ops.quantized.conv2d_relu(q, pk, 0.02, 0)
        return q

    def batch(n):
        return torch.quantize_per_tensor(torch.rand(n, 32, 22, 22).contiguous(memory_format=torch.channels_last), 0.02, 0, torch.quint8)

    for n in [32, 48]:
        whole, half = batch(n), batch(n // 2)
        torch.set_num_threads(2)
        two = timed_ms(lambda: net(whole), 1.5)
        torch.set_num_threads(1)
        one = timed_ms(lambda: net(half), 1.5)

        def halves():
            t = threading.Thread(target=lambda: (torch.set_num_threads(1), net(half)))
            t.start()
            net(half)
            t.join()

        both = timed_ms(halves, 1.5)
        print(f"{n} patches, conv2-5 int8: whole pass on 2 threads {two:.2f} ms, half on 1 thread {one:.2f} ms, halves on 2 threads {both:.2f} ms")


if __name__ == "__main__":
    layers(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
    split()
