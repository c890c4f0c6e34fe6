"""The forward pass of final-s2 layer by layer, in libtorch as grasp-model calls it (oneDNN's
fused conv + ReLU, channels-last), on random weights (speed does not depend on them):
  1. each layer's time at 384 patches, bf16;
  2. conv6-8 as convolutions against matrix products (grasp-model/src/fused.rs), bf16 and f32;
  3. whether a row's result depends on the other rows of its pass: random sub-batches of a
     1200-row pool, for bf16 and f32 products and for oneDNN convolutions;
  4. conv1 with its 3 input channels padded to 4 or 8, and as a 1x1 convolution on im2col.
One torch thread, as each grasp worker runs. Figures are printed, not asserted; the DESIGN.md
"Speed" section quotes them. Usage: "$GRASP_PYTHON" scripts/forward_layers.py (after
`source scripts/env.sh`)."""
import random, time
import torch
import torch.nn.functional as F

torch.set_num_threads(1)
torch.manual_seed(0)
random.seed(0)
CL = torch.channels_last
PLAN = [(3, 32, 1, 0)] + [(32, 64, 2, 1), (64, 64, 2, 1), (64, 64, 2, 1), (64, 128, 2, 1), (128, 128, 2, 1), (128, 128, 2, 1), (128, 128, 2, 1)]


def conv_relu(x, w, b, s, p):
    return torch.ops.mkldnn._convolution_pointwise(x, w, b, [p, p], [s, s], [1, 1], 1, "relu", [None], "")


def ms(f, reps=30):
    for _ in range(3):
        f()
    t = time.perf_counter()
    for _ in range(reps):
        f()
    return (time.perf_counter() - t) / reps * 1e3


def weights(kind):
    ws = [(torch.randn(o, i, 3, 3) * (2 / (9 * i)) ** 0.5) for i, o, _, _ in PLAN]
    return [w.to(kind).contiguous(memory_format=CL) for w in ws], [torch.randn(o).mul(0.01).to(kind) for _, o, _, _ in PLAN], ws


def patches(n, kind):
    return torch.rand(n, 24, 24, 3).to(kind).permute(0, 3, 1, 2)


def conv_tail(x, W, B):
    for (_, _, s, p), w, b in zip(PLAN, W, B):
        x = conv_relu(x, w, b, s, p)
    return x.flatten(1)


def product_tail(x, W, B, W64, B64):
    for (_, _, s, p), w, b in list(zip(PLAN, W, B))[:5]:
        x = conv_relu(x, w, b, s, p)
    x = x.permute(0, 2, 3, 1).reshape(x.shape[0], -1).float()
    m6 = W64[5][:, :, 1:, 1:].permute(0, 2, 3, 1).reshape(128, -1)
    for m in (m6, W64[6][:, :, 1, 1], W64[7][:, :, 1, 1]):
        x = F.linear(x, m.float(), None).relu_()
    return x


def differing_windows(f, pool, trials=60):
    ref, bad = f(pool), 0
    for _ in range(trials):
        n = random.randint(16, 1000)
        st = random.randint(0, len(pool) - n)
        bad += not torch.equal(f(pool[st:st + n]), ref[st:st + n])
    return bad


with torch.no_grad():
    print(f"torch {torch.__version__}, 1 thread")
    W, B, W64 = weights(torch.bfloat16)
    x = patches(384, torch.bfloat16)
    print("1. per layer, 384 patches, bf16 (ms):")
    for k, ((i, o, s, p), w, b) in enumerate(zip(PLAN, W, B)):
        print(f"   conv{k + 1} {i}->{o} on {x.shape[2]}x{x.shape[3]}: {ms(lambda: conv_relu(x, w, b, s, p)):.3f}")
        x = conv_relu(x, w, b, s, p)
    print("2. conv6-8 as convolutions vs f32 products (patches/s):")
    for kind in (torch.bfloat16, torch.float32):
        Wk, Bk, _ = weights(kind)
        for n in (192, 384, 768):
            x = patches(n, kind)
            a, b = ms(lambda: conv_tail(x, Wk, Bk)), ms(lambda: product_tail(x, Wk, Bk, W64, Bk))
            print(f"   {str(kind):15} {n:4} patches: convolutions {n / a * 1e3:7.0f}, products {n / b * 1e3:7.0f} ({a / b:.2f}x)")
    print("3. random sub-batches of 1200 rows whose rows differ from the same rows in the whole pool (of 60):")
    for kind in (torch.bfloat16, torch.float32):
        for i, o in ((130, 256), (512, 128), (128, 128)):
            w, b, pool = (torch.randn(o, i) * 0.1).to(kind), torch.randn(o).to(kind), torch.randn(1200, i).to(kind)
            print(f"   {str(kind):15} product {i}->{o}: {differing_windows(lambda v: F.linear(v, w, b), pool)}")
    for name, shape, w, s, p in (("conv2 on 22x22", (32, 22, 22), torch.randn(64, 32, 3, 3), 2, 1), ("conv7 on 1x1", (128, 1, 1), torch.randn(128, 128, 3, 3), 2, 1)):
        w, b = (w * 0.05).to(torch.bfloat16).contiguous(memory_format=CL), torch.randn(w.shape[0]).to(torch.bfloat16)
        pool = torch.randn(1200, *shape).to(torch.bfloat16).contiguous(memory_format=CL)
        print(f"   torch.bfloat16  oneDNN {name}: {differing_windows(lambda v: conv_relu(v, w, b, s, p), pool)}")
    print("4. conv1 variants, 384 patches, bf16 (ms):")
    x = patches(384, torch.bfloat16)
    w3 = W[0]
    print(f"   3 channels: {ms(lambda: conv_relu(x, w3, B[0], 1, 0)):.3f}")
    for c in (4, 8):
        wc = torch.zeros(32, c, 3, 3, dtype=torch.bfloat16)
        wc[:, :3] = w3
        xc = torch.zeros(384, 24, 24, c, dtype=torch.bfloat16)
        xc[..., :3] = x.permute(0, 2, 3, 1)
        wc, xc = wc.contiguous(memory_format=CL), xc.permute(0, 3, 1, 2)
        print(f"   padded to {c}: {ms(lambda: conv_relu(xc, wc, B[0], 1, 0)):.3f}")
    col = torch.zeros(384, 22, 22, 32, dtype=torch.bfloat16)
    col[..., :27] = x.permute(0, 2, 3, 1).unfold(1, 3, 1).unfold(2, 3, 1).reshape(384, 22, 22, 27)
    wcol = torch.zeros(32, 32, 1, 1, dtype=torch.bfloat16)
    wcol[:, :27, 0, 0] = w3.float().permute(0, 1, 2, 3).reshape(32, 27).to(torch.bfloat16)
    col, wcol = col.permute(0, 3, 1, 2), wcol.contiguous(memory_format=CL)
    print(f"   1x1 on im2col (27 of 32 channels; building it not counted): {ms(lambda: conv_relu(col, wcol, B[0], 1, 0)):.3f}")
