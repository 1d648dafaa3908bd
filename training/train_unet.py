#!/usr/bin/env python3
"""Train the U-Net of the gradient-circle localizer and export it to ONNX.

Reproduces the setup of the U-Net paper (DESIGN.md): the network maps a
camera image to the schematic target image (two radial gradient circles per
object in its class colour, on black). Defaults are the paper's Table I
settings where it gives them: Adam, learning rate 0.001, convolution weights
initialised from a normal distribution with std 0.05.

Made to train on a small CPU: a U-Net of configurable depth and width
(optionally with depthwise-separable convolutions), random crops of the
288x288 images (a fully convolutional net trains on crops and runs on the
full image), and a wall-clock budget.

The loss is a foreground-weighted mean squared error: the targets are
gradients (intensities that fall linearly with the distance from a circle's
centre), so the net is asked to regress the intensity of every pixel; a plain
MSE would be dominated by the ~97 % black pixels, so pixels inside a circle
weigh `--fg-weight` times more. Unlike a cross-entropy on classes, a squared
error on the ramp keeps the cone symmetric around its apex, which is what the
locator's sub-pixel centre relies on.

Validation uses the project's own evaluation: at each checkpoint the model is
exported and `pickcell eval --dataset VAL --model ... --json` is run (the
same code that reports the final figures); the best checkpoint by macro
recall plus precision, then centre error, is kept.

Writes the ONNX model and, beside it, `<model>.toml`: input size, classes and
colours, target case and circle geometry, normalization, the locator's pairing
distances and the training run's summary.

Usage: see training/README.md.
"""

import argparse
import copy
import json
import math
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

import widen  # training/widen.py, beside this script

try:
    from PIL import Image  # noqa: F401  (Debian python3-pil, used if present)
except ImportError:  # pragma: no cover
    Image = None


def read_png(path):
    """Read an 8-bit RGB PNG as an HxWx3 uint8 array."""
    if Image is not None:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8)
    import cv2  # python3-opencv

    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"train_unet: cannot read image {path}")
    return bgr[:, :, ::-1].copy()


REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def dataset_name(root):
    """How `<model>.toml` names a dataset: its path relative to the repository
    when it lies inside it (e.g. `data/train`), else only its folder's name, so
    that no machine-local path is committed; `dataset_command` says how to
    make it again."""
    path = os.path.abspath(root)
    rel = os.path.relpath(path, REPO)
    if rel == os.pardir or rel.startswith(os.pardir + os.sep):
        return os.path.basename(os.path.normpath(path))
    return rel


def read_index(root):
    """`dataset.json` of a dataset folder."""
    path = os.path.join(root, "dataset.json")
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError) as e:
        raise SystemExit(f"train_unet: {path}: {e}")


PROCEDURAL = ("plastic-plate", "anti-slip-grey", "anti-slip-green", "wooden-slats", "old-desk", "carpet")


def dataset_command(meta):
    """The command that makes the dataset again (without `--out`) and whether
    it is exact: the one `pickcell dataset generate` recorded in
    `dataset.json` (`command`), else one rebuilt from the index's seed, frame
    count, size and surfaces (older datasets; options the index does not
    record are left at their defaults), or "" for imported photos."""
    if meta.get("command"):
        return meta["command"], True
    if meta.get("source") != "sim" or meta.get("seed") is None:
        return "", False
    cmd = (f"pickcell dataset generate --count {len(meta['frames'])} --seed {meta['seed']} "
           f"--size {meta['size']}")
    bg = meta.get("backgrounds") or []
    if bg and all(b in PROCEDURAL for b in bg):
        # the order of first use; the generator draws from the order given,
        # so the same frames need the original order (hence `exact = false`)
        cmd += f" --surfaces {','.join(bg)}"
    elif bg:
        cmd += f" --backgrounds {os.path.basename(os.path.dirname(bg[0]))}"
    return cmd, False


def load_dataset(root, case):
    """Images, targets (for the case) and labels of a `pickcell dataset` folder."""
    meta_path = os.path.join(root, "dataset.json")
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except OSError as e:
        raise SystemExit(f"train_unet: {meta_path}: {e}")
    images, targets, labels = [], [], []
    tdir = os.path.join(root, f"targets-case{case}")
    if not os.path.isdir(tdir):
        raise SystemExit(
            f"train_unet: {tdir} missing; render it with "
            f"`pickcell dataset targets --dataset {root} --case {case}`"
        )
    for item in meta["frames"]:
        images.append(read_png(os.path.join(root, item["image"])))
        targets.append(read_png(os.path.join(tdir, os.path.basename(item["image"]))))
        with open(os.path.join(root, item["label"])) as f:
            labels.append(json.load(f))
    return meta, np.stack(images), np.stack(targets), labels


class Conv(nn.Module):
    """3x3 convolution + batch norm + ReLU; depthwise-separable when asked."""

    def __init__(self, cin, cout, separable):
        super().__init__()
        if separable and cin > 3:
            self.conv = nn.Sequential(
                nn.Conv2d(cin, cin, 3, padding=1, groups=cin, bias=False),
                nn.Conv2d(cin, cout, 1, bias=False),
            )
        else:
            self.conv = nn.Conv2d(cin, cout, 3, padding=1, bias=False)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, x):
        return F.relu(self.bn(self.conv(x)))


class UNet(nn.Module):
    """A U-Net: `depth` down/up levels, `width` channels at the top, doubling per level."""

    def __init__(self, depth=3, width=8, separable=False, cin=3, cout=3):
        super().__init__()
        chans = [width * 2**i for i in range(depth + 1)]
        self.down = nn.ModuleList()
        c = cin
        for ch in chans[:-1]:
            self.down.append(nn.Sequential(Conv(c, ch, separable), Conv(ch, ch, separable)))
            c = ch
        self.bottom = nn.Sequential(Conv(c, chans[-1], separable), Conv(chans[-1], chans[-1], separable))
        self.ups = nn.ModuleList()
        self.up_convs = nn.ModuleList()
        c = chans[-1]
        for ch in reversed(chans[:-1]):
            # nearest 2x upsampling + 1x1 convolution: on this CPU much faster
            # to train than a transposed convolution, and the same to ONNX Runtime
            self.ups.append(nn.Sequential(nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv2d(c, ch, 1)))
            self.up_convs.append(nn.Sequential(Conv(2 * ch, ch, separable), Conv(ch, ch, separable)))
            c = ch
        self.head = nn.Conv2d(c, cout, 1)

    def forward(self, x):
        skips = []
        for blk in self.down:
            x = blk(x)
            skips.append(x)
            x = F.max_pool2d(x, 2)
        x = self.bottom(x)
        for up, blk, skip in zip(self.ups, self.up_convs, reversed(skips)):
            x = blk(torch.cat([up(x), skip], dim=1))
        return self.head(x)


def crop_origin(label, size, crop, p_object):
    """Top-left corner of a random crop. With probability `p_object` the crop
    holds a random labelled object's centre in its middle half (objects cover
    a few per cent of a frame, so uniform crops would mostly show the table)."""
    objs = label["objects"]
    if objs and random.random() < p_object:
        o = random.choice(objs)
        cu, cv = o["center_px"]
        u = int(round(cu - random.uniform(crop / 4, 3 * crop / 4)))
        v = int(round(cv - random.uniform(crop / 4, 3 * crop / 4)))
        return min(max(u, 0), size - crop), min(max(v, 0), size - crop)
    return random.randint(0, size - crop), random.randint(0, size - crop)


def init_normal(model, std):
    """The paper's initialization: weights ~ N(0, std), biases 0."""
    for m in model.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.normal_(m.weight, 0.0, std)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def count_flops(model, size):
    """Multiply-accumulates x 2 of the convolutions for a 1x3xSxS input."""
    flops = 0

    def hook(m, inp, out):
        nonlocal flops
        if isinstance(m, nn.Conv2d):
            k = m.kernel_size[0] * m.kernel_size[1] * (m.in_channels // m.groups)
            flops += 2 * k * out.numel()
        elif isinstance(m, nn.ConvTranspose2d):
            k = m.kernel_size[0] * m.kernel_size[1] * m.out_channels
            flops += 2 * k * inp[0].numel()

    hooks = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d))]
    model.eval()
    with torch.no_grad():
        model(torch.zeros(1, 3, size, size))
    for h in hooks:
        h.remove()
    return flops


def export_onnx(model, path, size):
    # a copy: Module.to() works in place, and training goes on channels-last
    model = copy.deepcopy(model).to(memory_format=torch.contiguous_format)
    model.eval()
    dummy = torch.zeros(1, 3, size, size)
    torch.onnx.export(
        model,
        dummy,
        path,
        input_names=["image"],
        output_names=["target"],
        dynamic_axes={"image": {0: "n", 2: "h", 3: "w"}, "target": {0: "n", 2: "h", 3: "w"}},
        opset_version=13,
        do_constant_folding=True,
    )


def pair_distances(meta, labels, spec):
    """Per class [min, max] distance (px) between an object's two circles, widened by 25 %."""
    f = spec["end_fraction"]
    k = 1.0 if spec["case"] == 2 else 2.0
    out = {c["name"]: [math.inf, 0.0] for c in meta["classes"]}
    for lab in labels:
        for o in lab["objects"]:
            half = math.hypot(o["end_px"][0] - o["center_px"][0], o["end_px"][1] - o["center_px"][1])
            d = k * f * half
            r = out.setdefault(o["class"], [math.inf, 0.0])
            r[0] = min(r[0], d)
            r[1] = max(r[1], d)
    res = {}
    for name, (lo, hi) in out.items():
        if math.isinf(lo):
            continue
        res[name] = [round(lo * 0.75, 3), round(hi * 1.25, 3)]
    return res


def previous_training(init_from):
    """Totals of the runs behind `--init-from`'s weights, from the `.toml` beside
    them: `runs`, `total_steps`, `total_train_seconds` (a description written
    before these fields counts as one run of its `steps` and `train_seconds`)."""
    if not init_from:
        return {}
    path = os.path.splitext(init_from)[0] + ".toml"
    if not os.path.isfile(path):
        print(f"train_unet: {path} not found: the totals count this run only", flush=True)
        return {}
    import tomllib

    with open(path, "rb") as f:
        t = tomllib.load(f).get("training", {})
    return {
        "runs": t.get("runs", 1),
        "total_steps": t.get("total_steps", t.get("steps", 0)),
        "total_train_seconds": t.get("total_train_seconds", t.get("train_seconds", 0.0)),
    }


def write_meta(path, args, meta, spec, pairs, summary):
    """`models/unet.toml`: everything the Rust side needs to run the model."""
    lines = [
        "# U-Net localizer model description, written by training/train_unet.py.",
        "# Read by src/vision/unet.rs; sizes in pixels of the model's input image.",
        "",
        "[model]",
        f'onnx = "{os.path.basename(args.out)}"',
        'input_name = "image"',
        'output_name = "target"',
        f"input_width = {meta['size']}",
        f"input_height = {meta['size']}",
        "",
        "# input = (rgb / 255 - mean) / std, per channel R, G, B",
        "[normalization]",
        f"mean = [{', '.join(str(x) for x in args.mean)}]",
        f"std = [{', '.join(str(x) for x in args.std)}]",
        "",
        "[target]",
        f"case = {spec['case']}",
        f"big_radius_px = {spec['big_radius_px']}",
        f"small_radius_px = {spec['small_radius_px']}",
        f"end_fraction = {spec['end_fraction']}",
        "",
        "[locator]",
        f"peak_threshold = {args.peak_threshold}",
        "",
    ]
    for c in meta["classes"]:
        if c["name"] not in pairs:
            continue
        lines += [
            "[[classes]]",
            f'name = "{c["name"]}"',
            f"colour = [{', '.join(str(x) for x in c['colour'])}]",
            f"symmetry_deg = {c['symmetry_deg']}",
            f"pair_distance_px = [{pairs[c['name']][0]}, {pairs[c['name']][1]}]",
            "",
        ]
    lines.append("[training]")
    for k, v in summary.items():
        if isinstance(v, str):
            lines.append(f'{k} = "{v}"')
        elif isinstance(v, bool):
            lines.append(f"{k} = {'true' if v else 'false'}")
        else:
            lines.append(f"{k} = {v}")
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def run_eval(args, onnx_path, toml_path):
    """The project's evaluation on the validation set; None when not configured."""
    if not args.eval_bin or not args.val:
        return None
    cmd = [
        args.eval_bin,
        "eval",
        "--dataset",
        args.val,
        "--localizer",
        "unet",
        "--model",
        onnx_path,
        "--meta",
        toml_path,
        "--json",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        print(f"train_unet: eval failed: {p.stderr.strip()}", file=sys.stderr)
        return None
    return json.loads(p.stdout)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, action="append",
                    help="training set (pickcell dataset generate); repeat to train on several")
    ap.add_argument("--val", help="validation set for the project's evaluation")
    ap.add_argument("--case", type=int, default=2, choices=[1, 2])
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--width", type=int, default=8)
    ap.add_argument("--separable", action="store_true", help="depthwise-separable 3x3 convolutions")
    ap.add_argument("--lr", type=float, default=0.001, help="Adam learning rate (paper: 0.001)")
    ap.add_argument("--lr-final", type=float, default=None,
                    help="anneal the learning rate from --lr to this along a cosine over the "
                         "run (its minutes, or --max-steps when given); default: constant --lr")
    ap.add_argument("--init-std", type=float, default=0.05, help="normal init std (paper: 0.05)")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--crop", type=int, default=96, help="random crop side (px); 0 = whole images")
    ap.add_argument("--fg-weight", type=float, default=10.0)
    ap.add_argument("--object-crops", type=float, default=0.8,
                    help="share of crops centred near a labelled object")
    ap.add_argument("--minutes", type=float, default=30.0, help="wall-clock training budget")
    ap.add_argument("--max-steps", type=int, default=0, help="stop after this many steps (0 = budget only)")
    ap.add_argument("--eval-every", type=float, default=5.0, help="minutes between validations")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--peak-threshold", type=float, default=0.4)
    ap.add_argument("--out", default="models/unet.onnx")
    ap.add_argument("--init-from", help="start from these PyTorch weights (a previous run's .pt)")
    ap.add_argument("--widen-from",
                    help="start from a narrower run's .pt, widened to --width so that it computes "
                         "the same (Net2WiderNet, training/widen.py); same depth, not separable")
    ap.add_argument("--widen-noise", type=float, default=0.01,
                    help="noise added to the widened weights, a share of each tensor's std")
    ap.add_argument("--eval-bin", help="the pickcell binary for validation (e.g. target/release/pickcell)")
    args = ap.parse_args()
    if args.lr_final is not None and not 0.0 < args.lr_final <= args.lr:
        ap.error(f"--lr-final {args.lr_final}: must be above 0 and at most --lr ({args.lr})")
    if args.init_from and not os.path.isfile(args.init_from):
        ap.error(f"--init-from {args.init_from}: no such file (a previous run's .pt)")
    if args.widen_from and (args.init_from or args.separable):
        ap.error("--widen-from: not with --init-from or --separable")
    if args.widen_from and not os.path.isfile(args.widen_from):
        ap.error(f"--widen-from {args.widen_from}: no such file (a previous run's .pt)")

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    random.seed(args.seed)
    np.random.seed(args.seed)

    t0 = time.time()
    sets = [load_dataset(d, args.case) for d in args.data]
    meta = sets[0][0]
    for d, (m, im, _, _) in zip(args.data, sets):
        if im.shape[1:] != sets[0][1].shape[1:] or m["classes"] != meta["classes"]:
            raise SystemExit(f"train_unet: {d}: another image size or other classes than {args.data[0]}")
    imgs = np.concatenate([s[1] for s in sets])
    tgts = np.concatenate([s[2] for s in sets])
    labels = [lab for s in sets for lab in s[3]]
    del sets
    spec = dict(meta["target"])
    spec["case"] = args.case
    n, size = imgs.shape[0], imgs.shape[1]
    meta["size"] = size
    args.mean = [round(float(imgs[..., c].mean()) / 255.0, 4) for c in range(3)]
    args.std = [round(float(imgs[..., c].std()) / 255.0, 4) for c in range(3)]
    pairs = pair_distances(meta, labels, spec)
    print(f"train_unet: {n} images {size}x{size}, case {args.case}, loaded in {time.time() - t0:.1f} s", flush=True)

    x_all = torch.from_numpy(imgs).permute(0, 3, 1, 2).float().div_(255.0)
    mean = torch.tensor(args.mean).view(1, 3, 1, 1)
    std = torch.tensor(args.std).view(1, 3, 1, 1)
    x_all = (x_all - mean) / std
    y_all = torch.from_numpy(tgts).permute(0, 3, 1, 2).float().div_(255.0)

    model = UNet(args.depth, args.width, args.separable)
    init_normal(model, args.init_std)
    if args.init_from:
        model.load_state_dict(torch.load(args.init_from))
    if args.widen_from:
        small = torch.load(args.widen_from)
        try:
            wide = widen.widen_state(small, args.depth, args.width, args.seed, args.widen_noise)
            diff = widen.check(UNet, small, args.depth, args.width)
            model.load_state_dict(wide)
        except (ValueError, KeyError, RuntimeError) as e:
            raise SystemExit(f"train_unet: --widen-from {args.widen_from}: {e}")
        print(f"train_unet: widened {args.widen_from} from width {widen.narrow_width(small)} to "
              f"{args.width} (noiseless output differs by {diff:.2e}), noise {args.widen_noise}", flush=True)
        if diff > 1e-3:
            raise SystemExit(f"train_unet: --widen-from {args.widen_from}: the widened net differs "
                             f"by {diff} from the narrow one")
    # read now: the run may overwrite the files it started from
    prior = previous_training(args.init_from or args.widen_from)
    # channels-last tensors take oneDNN's convolutions (3-5x faster here)
    model = model.to(memory_format=torch.channels_last)
    params = sum(p.numel() for p in model.parameters())
    flops = count_flops(model, size)
    print(f"train_unet: depth {args.depth} width {args.width} separable {args.separable}: "
          f"{params} parameters, {flops / 1e9:.3f} GFLOP per {size}x{size} frame", flush=True)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)

    out_dir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(out_dir, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix="unet-ckpt-")
    best, best_key, best_state = None, None, None
    step, epoch_loss, seen = 0, 0.0, 0
    start = time.time()
    last_eval = start
    crop = args.crop if 0 < args.crop < size else size
    budget = args.minutes * 60.0
    while True:
        model.train()
        idx = np.random.randint(0, n, size=args.batch)
        if crop < size:
            xs, ys = [], []
            for i in idx:
                u, v = crop_origin(labels[i], size, crop, args.object_crops)
                xs.append(x_all[i, :, v : v + crop, u : u + crop])
                ys.append(y_all[i, :, v : v + crop, u : u + crop])
            xb, yb = torch.stack(xs), torch.stack(ys)
        else:
            xb, yb = x_all[idx], y_all[idx]
        xb = xb.contiguous(memory_format=torch.channels_last)
        if args.lr_final is not None:
            frac = step / args.max_steps if args.max_steps else (time.time() - start) / budget
            frac = min(max(frac, 0.0), 1.0)
            lr = args.lr_final + 0.5 * (args.lr - args.lr_final) * (1.0 + math.cos(math.pi * frac))
            for g in opt.param_groups:
                g["lr"] = lr
        pred = model(xb)
        w = 1.0 + (args.fg_weight - 1.0) * (yb.amax(dim=1, keepdim=True) > 0).float()
        loss = (w * (pred - yb) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        epoch_loss += loss.item()
        seen += 1
        now = time.time()
        done = now - start >= budget or (args.max_steps and step >= args.max_steps)
        if step % 50 == 0:
            print(f"train_unet: step {step} loss {epoch_loss / seen:.5f} ({now - start:.0f} s)", flush=True)
            epoch_loss, seen = 0.0, 0
        if done or now - last_eval >= args.eval_every * 60.0:
            last_eval = now
            onnx_path = os.path.join(tmp, "unet.onnx")
            toml_path = os.path.join(tmp, "unet.toml")
            export_onnx(model, onnx_path, size)
            write_meta(toml_path, args, meta, spec, pairs, {"step": step})
            res = run_eval(args, onnx_path, toml_path)
            if res is not None:
                # recall and precision weigh the same: on photographed,
                # cluttered tables a net can find every part and many more
                key = (round(res["recall"] + res["precision"], 4), -(res["mean_center_err_px"] or 99.0))
                print(f"train_unet: step {step} validation: precision {res['precision']:.4f} "
                      f"recall {res['recall']:.4f} angle {res['mean_angle_err_deg']} deg "
                      f"centre {res['mean_center_err_px']} px", flush=True)
                if best_key is None or key > best_key:
                    best_key, best = key, res
                    best_state = {k: v.clone() for k, v in model.state_dict().items()}
                    best_state["__step"] = step
            if done:
                break
    train_s = time.time() - start
    best_step = step
    if best_state is not None:
        best_step = best_state.pop("__step")
        model.load_state_dict(best_state)
    export_onnx(model, args.out, size)
    # the PyTorch weights too, so a later run can fine-tune (--init-from)
    torch.save(model.state_dict(), os.path.splitext(args.out)[0] + ".pt")
    cmds = [dataset_command(read_index(d)) for d in args.data]
    train_cmd = (" + ".join(c[0] for c in cmds), all(c[1] for c in cmds))
    val_cmd = dataset_command(read_index(args.val)) if args.val else ("", False)
    summary = {
        "dataset": " + ".join(dataset_name(d) for d in args.data),
        "dataset_command": train_cmd[0],
        "dataset_command_exact": train_cmd[1],
        "images": n,
        "validation": dataset_name(args.val) if args.val else "",
        "validation_command": val_cmd[0],
        "validation_command_exact": val_cmd[1],
        "depth": args.depth,
        "width": args.width,
        "separable": args.separable,
        "parameters": params,
        "flops_per_frame": flops,
        "optimizer": "Adam",
        "lr": args.lr,
        "lr_final": args.lr_final if args.lr_final is not None else args.lr,
        "init_std": args.init_std,
        "init_from": dataset_name(args.init_from) if args.init_from else "",
        "widened_from": dataset_name(args.widen_from) if args.widen_from else "",
        # the whole training behind the model, over the runs it continues
        "runs": prior.get("runs", 1 if args.init_from or args.widen_from else 0) + 1,
        "total_steps": prior.get("total_steps", 0) + step,
        "total_train_seconds": round(prior.get("total_train_seconds", 0.0) + train_s, 1),
        "batch": args.batch,
        "crop_px": crop,
        "object_crops": args.object_crops,
        "loss": f"foreground-weighted MSE (fg weight {args.fg_weight})",
        "steps": step,
        "best_step": best_step,
        "train_seconds": round(train_s, 1),
        "threads": args.threads,
        "torch": torch.__version__,
        "machine": os.uname().machine,
        "cpu": _cpu_name(),
    }
    if best is not None:
        summary.update({
            "val_precision": best["precision"],
            "val_recall": best["recall"],
            "val_mean_angle_err_deg": best["mean_angle_err_deg"] if best["mean_angle_err_deg"] is not None else -1,
            "val_mean_center_err_px": best["mean_center_err_px"] if best["mean_center_err_px"] is not None else -1,
        })
    toml_out = os.path.splitext(args.out)[0] + ".toml"
    write_meta(toml_out, args, meta, spec, pairs, summary)
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"train_unet: wrote {args.out} ({os.path.getsize(args.out)} bytes) and {toml_out}; "
          f"{step} steps in {train_s:.0f} s", flush=True)


def _cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip().replace('"', "")
    except OSError:
        pass
    return "unknown"


if __name__ == "__main__":
    main()
