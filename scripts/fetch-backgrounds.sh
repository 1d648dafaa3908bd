#!/usr/bin/env bash
# Table surfaces for training the U-Net (issue 18, training/README.md):
# photographs, wallpapers and texture tiles from Debian packages, fetched
# with `apt-get download` (the packages are not installed) and converted to
# PNG in the ignored folder third_party/backgrounds/, with SOURCES.tsv naming
# each picture's package, file and licence.
#
# Not taken: the pictures of opencv-doc, kept for judging (docs/surfaces.md).
# Idempotent: when SOURCES.tsv is there and complete, it does nothing.
set -euo pipefail
cd "$(dirname "$0")/.."

DEST="third_party/backgrounds"
PY=/usr/bin/python3
# `fetch-backgrounds.sh val` (or `val-photo`): the validation tables
# instead, pictures used neither for training nor for judging, to choose a
# run's checkpoint and threshold on tables it never saw (training/README.md)
SET="${1:-train}"
# package=licence of the pictures taken (from each package's copyright file)
PACKAGES=(
  "gimp-data=GPL-3+"
  "mate-backgrounds=GPL-2+"
  "gnome-backgrounds=CC-BY-SA-3.0"
  "python3-skimage=BSD-3-clause/CC0 (skimage/data/README.txt)"
  "ukui-wallpapers=CC-BY-SA-3.0"
  "lomiri-wallpapers-20.04=CC-BY-SA-3.0"
  "mypaint-data-extras=CC0-1.0"
)
case "${SET}" in
  train) ;;
  val) DEST="third_party/backgrounds-val"; PACKAGES=("plasma-workspace-wallpapers=GPL-2+") ;;
  # photographs (Ubuntu's wallpaper contest of 2016: landscapes, plants,
  # things), which wallpapers of abstract art are not (stop 34)
  val-photo) DEST="third_party/backgrounds-valphoto"; PACKAGES=("lomiri-wallpapers-16.04=CC-BY-4.0/CC-BY-SA-4.0/CC0-1.0 (per file, its copyright)") ;;
  *) echo "fetch-backgrounds: the argument is \`val\`, \`val-photo\` or nothing, got \`${SET}\`" >&2; exit 2 ;;
esac
STAMP="${DEST}/SOURCES.tsv"
# done when SOURCES.tsv names a picture of every package above (a folder
# made before a package was added is made again)
complete=1
[ -s "${STAMP}" ] || complete=0
for p in "${PACKAGES[@]}"; do
  [ "${complete}" = 1 ] && cut -f2 "${STAMP}" | grep -qx "${p%%=*}" || complete=0
done
if [ "${complete}" = 1 ]; then
  echo "fetch-backgrounds: $(tail -n +2 "${STAMP}" | wc -l) pictures present in ${DEST}"
  exit 0
fi
work="$(mktemp -d)"
trap 'rm -rf "${work}"' EXIT
chmod 755 "${work}"
names=()
for p in "${PACKAGES[@]}"; do names+=("${p%%=*}"); done
echo "fetch-backgrounds: downloading ${names[*]}"
(cd "${work}" && apt-get download -q "${names[@]}" >/dev/null 2>&1) || {
  # the package lists may be missing on a fresh machine
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -q >/dev/null
  (cd "${work}" && apt-get download -q "${names[@]}" >/dev/null)
}
for p in "${PACKAGES[@]}"; do
  n="${p%%=*}"
  mkdir -p "${work}/x/${n}"
  dpkg-deb -x "${work}/${n}"_*.deb "${work}/x/${n}"
done
mkdir -p "${DEST}"
rm -f "${DEST}"/*.png
"${PY}" scripts/convert_backgrounds.py "${work}/x" "${DEST}" "${PACKAGES[@]}"
echo "fetch-backgrounds: $(tail -n +2 "${STAMP}" | wc -l) pictures in ${DEST}"
