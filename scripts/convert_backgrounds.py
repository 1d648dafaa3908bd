"""Convert the training (or validation) surfaces of scripts/fetch-backgrounds.sh to PNG.

usage: convert_backgrounds.py EXTRACTED_DIR DEST PACKAGE=LICENCE...

Photographs and wallpapers are scaled to at most MAX_SIDE px a side; GIMP
pattern tiles (.pat, read here: a big-endian header, then raw pixels) are
tiled to at least TILE_MIN px a side, as a texture repeats on a real table.
Writes DEST/<package>-<name>.png and DEST/SOURCES.tsv.
"""
import pathlib
import struct
import sys

import cv2
import numpy as np

MAX_SIDE = 800
TILE_MIN = 640
# scikit-image's sample pictures taken (the others are tiny, binary or
# synthetic test patterns)
SKIMAGE = {
    "astronaut.png", "brick.png", "camera.png", "chelsea.png", "coffee.png",
    "coins.png", "grass.png", "gravel.png", "hubble_deep_field.jpg",
    "rocket.jpg", "motorcycle_left.png", "page.png", "text.png", "retina.jpg",
    "ihc.png", "moon.png",
}


def read_pat(path):
    data = path.read_bytes()
    hsize, version, w, h, nb = struct.unpack(">5I", data[:20])
    if data[20:24] != b"GPAT" or version != 1 or nb not in (1, 2, 3, 4):
        raise ValueError(f"{path}: not a GIMP pattern")
    px = np.frombuffer(data[hsize:hsize + w * h * nb], np.uint8).reshape(h, w, nb)
    if nb <= 2:
        rgb = np.repeat(px[:, :, :1], 3, axis=2)
    else:
        rgb = px[:, :, :3]
    return np.ascontiguousarray(rgb[:, :, ::-1])  # BGR


def tile(img):
    h, w = img.shape[:2]
    ry = -(-TILE_MIN // h)
    rx = -(-TILE_MIN // w)
    return np.tile(img, (ry, rx, 1)) if rx > 1 or ry > 1 else img


def shrink(img):
    h, w = img.shape[:2]
    s = MAX_SIDE / max(h, w)
    if s < 1.0:
        img = cv2.resize(img, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
    return img


def taken(root, pkg, folder, suffixes=(".jpg", ".png")):
    """Every picture under `folder` of package `pkg`, sorted."""
    base = root / pkg / folder
    for p in sorted(base.rglob("*")):
        if p.suffix.lower() in suffixes:
            yield pkg, p.relative_to(root / pkg), None


def pictures(root):
    """(package, path inside the package, BGR image) for every picture taken."""
    gimp = root / "gimp-data/usr/share/gimp/2.0/patterns"
    for p in sorted(gimp.rglob("*.pat")):
        yield "gimp-data", p.relative_to(root / "gimp-data"), tile(read_pat(p))
    mate = root / "mate-backgrounds/usr/share/backgrounds/mate"
    for p in sorted(mate.rglob("*")):
        if p.suffix.lower() in (".jpg", ".png") and "_3840x" not in p.name and "_5640x" not in p.name:
            yield "mate-backgrounds", p.relative_to(root / "mate-backgrounds"), None
    gnome = root / "gnome-backgrounds/usr/share/backgrounds/gnome"
    for p in sorted(gnome.glob("*.webp")):
        yield "gnome-backgrounds", p.relative_to(root / "gnome-backgrounds"), None
    sk = next((root / "python3-skimage").rglob("skimage/data"), None)
    if sk is not None:
        for p in sorted(sk.iterdir()):
            if p.name in SKIMAGE:
                yield "python3-skimage", p.relative_to(root / "python3-skimage"), None
    # stop 33: Ubuntu Kylin's and Lomiri's wallpapers (abstract art, a tree
    # trunk, a painting), MyPaint's paper, canvas and cork textures
    yield from taken(root, "ukui-wallpapers", "usr/share/backgrounds")
    yield from taken(root, "lomiri-wallpapers-20.04", "usr/share/backgrounds")
    yield from taken(root, "mypaint-data-extras", "usr/share/mypaint/backgrounds")
    # the photographed validation tables (fetch-backgrounds.sh val-photo):
    # Ubuntu's 2016 wallpaper contest, photographs
    yield from taken(root, "lomiri-wallpapers-16.04", "usr/share/backgrounds")
    # the validation tables (fetch-backgrounds.sh val): KDE Plasma's
    # wallpapers, one picture each, the size nearest 1920 px wide
    plasma = root / "plasma-workspace-wallpapers/usr/share/wallpapers"
    if plasma.is_dir():
        for wp in sorted(d for d in plasma.iterdir() if (d / "contents/images").is_dir()):
            imgs = [p for p in (wp / "contents/images").iterdir() if p.suffix.lower() in (".jpg", ".png")]
            width = lambda p: int(p.stem.split("x")[0]) if p.stem.split("x")[0].isdigit() else 0
            if imgs:
                best = min(imgs, key=lambda p: (abs(width(p) - 1920), p.name))
                yield "plasma-workspace-wallpapers", best.relative_to(root / "plasma-workspace-wallpapers"), None


def main():
    root = pathlib.Path(sys.argv[1])
    dest = pathlib.Path(sys.argv[2])
    licences = dict(a.split("=", 1) for a in sys.argv[3:])
    rows = ["file\tpackage\tsource\tlicence\twidth\theight"]
    for pkg, rel, img in pictures(root):
        if img is None:
            img = cv2.imread(str(root / pkg / rel), cv2.IMREAD_COLOR)
            if img is None:
                print(f"convert_backgrounds: {rel}: unreadable, skipped", file=sys.stderr)
                continue
        img = shrink(img)
        parts = rel.with_suffix("").parts
        # a Plasma wallpaper is named by its folder (.../NAME/contents/images/WxH)
        keep = [parts[-4]] if pkg == "plasma-workspace-wallpapers" else list(parts[-2:])
        stem = "-".join(keep).lower().replace(" ", "_")
        name = f"{pkg}-{stem}.png"
        cv2.imwrite(str(dest / name), img)
        h, w = img.shape[:2]
        rows.append(f"{name}\t{pkg}\t/{rel}\t{licences.get(pkg, '?')}\t{w}\t{h}")
    (dest / "SOURCES.tsv").write_text("\n".join(rows) + "\n")


if __name__ == "__main__":
    main()
