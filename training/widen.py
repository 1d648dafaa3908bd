"""Net2WiderNet for train_unet.py's U-Net: a wider net that computes what a
narrower one computes, so that a grown model starts from the trained one.

Chen, Goodfellow and Shlens, "Net2Net: Accelerating Learning via Knowledge
Transfer" (ICLR 2016), section 3.1: every channel of the wider layer is a
copy of a channel of the narrower one (the first ones of themselves, the
rest drawn at random), and the layer that reads them divides each input
channel's weights by the number of its copies. Batch norm copies its
parameters and statistics with the channel. A U-Net's skip concatenation
reads two widened tensors: each half keeps its own copy map.

The copies are exact, so without noise the wider net's output equals the
narrower one's (`widen_state` is checked by `check`). `noise` then adds
N(0, noise * the tensor's std) to the widened convolution weights, as the
paper does, or the copies would get equal gradients and stay copies.
"""

import torch


def _map(c, big, gen):
    """Which narrow channel each of `big` channels copies, and the copy counts."""
    g = torch.cat([torch.arange(c), torch.randint(0, c, (big - c,), generator=gen)])
    return g, torch.bincount(g, minlength=c).float()


def narrow_width(state):
    """The width (channels at the top level) of a saved U-Net state."""
    return int(state["down.0.0.conv.weight"].shape[0])


def widen_state(small, depth, width, seed=1, noise=0.0):
    """The state dict of a `depth`-level U-Net of `width` channels computing what
    the narrower saved state `small` computes (plus `noise`, see the module)."""
    w = narrow_width(small)
    levels = len({k.split(".")[1] for k in small if k.startswith("down.")})
    if levels != depth:
        raise ValueError(f"the saved net has depth {levels}, not {depth} (--depth)")
    if width < w:
        raise ValueError(f"width {width} is narrower than the saved net's {w}")
    gen = torch.Generator().manual_seed(seed)
    big = {}
    widened = []

    def conv_bn(prefix, g_in, n_in, g_out):
        wt = small[prefix + ".conv.weight"]
        big[prefix + ".conv.weight"] = wt[g_out][:, g_in] / n_in[g_in].view(1, -1, 1, 1)
        widened.append(prefix + ".conv.weight")
        for k in ("weight", "bias", "running_mean", "running_var"):
            big[f"{prefix}.bn.{k}"] = small[f"{prefix}.bn.{k}"][g_out].clone()
        big[f"{prefix}.bn.num_batches_tracked"] = small[f"{prefix}.bn.num_batches_tracked"].clone()

    def block(prefix, g, n, c, C):
        ga, na = _map(c, C, gen)
        conv_bn(prefix + ".0", g, n, ga)
        gb, nb = _map(c, C, gen)
        conv_bn(prefix + ".1", ga, na, gb)
        return gb, nb

    g, n = torch.arange(3), torch.ones(3)
    skips = []
    for i in range(depth):
        g, n = block(f"down.{i}", g, n, w * 2**i, width * 2**i)
        skips.append((g, n))
    g, n = block("bottom", g, n, w * 2**depth, width * 2**depth)
    for k in range(depth):
        level = depth - 1 - k
        c, C = w * 2**level, width * 2**level
        gu, nu = _map(c, C, gen)
        wt = small[f"ups.{k}.1.weight"]
        big[f"ups.{k}.1.weight"] = wt[gu][:, g] / n[g].view(1, -1, 1, 1)
        big[f"ups.{k}.1.bias"] = small[f"ups.{k}.1.bias"][gu].clone()
        widened.append(f"ups.{k}.1.weight")
        gs, ns = skips[level]
        # torch.cat([up(x), skip]): the narrow net's channels c.. are the skip's
        g_cat, n_cat = torch.cat([gu, gs + c]), torch.cat([nu, ns])
        g, n = block(f"up_convs.{k}", g_cat, n_cat, c, C)
    big["head.weight"] = small["head.weight"][:, g] / n[g].view(1, -1, 1, 1)
    big["head.bias"] = small["head.bias"].clone()
    widened.append("head.weight")
    if noise > 0.0:
        for k in widened:
            t = big[k]
            big[k] = t + noise * float(t.std()) * torch.randn(t.shape, generator=gen)
    return big


def check(model_cls, small, depth, width, size=64):
    """Largest difference between the narrow net's output and its noiseless
    widening's, in eval mode on a random input."""
    a = model_cls(depth, narrow_width(small))
    a.load_state_dict(small)
    b = model_cls(depth, width)
    b.load_state_dict(widen_state(small, depth, width))
    a.eval()
    b.eval()
    x = torch.randn(2, 3, size, size, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        return float((a(x) - b(x)).abs().max())
