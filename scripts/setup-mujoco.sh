#!/usr/bin/env bash
# Fetches what src/env/ builds against, from PyPI only (no other download):
#   .deps/mujoco-3.17.0/libmujoco.so.3.17.0 (+ libmujoco.so symlink), from the
#       `mujoco==3.17.0` wheel; mujoco-rs links it through
#       MUJOCO_DYNAMIC_LINK_DIR and build.rs records this folder as the rpath.
#   .deps/gymnasium-1.4.0/assets/*.xml, from the `gymnasium==1.4.0` wheel; the
#       env models are compiled into the binary from here (LVREP_GYM_ASSETS).
# Both paths are set in .cargo/config.toml. Idempotent: nothing is fetched
# when the files are already in place. .deps/ is git-ignored.
#
#   scripts/setup-mujoco.sh
#   PYTHON=python3.11 scripts/setup-mujoco.sh
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
deps="$repo_root/.deps"
wheels="$deps/wheels"
mujoco_version=3.17.0
gym_version=1.4.0
libdir="$deps/mujoco-$mujoco_version"
assets="$deps/gymnasium-$gym_version/assets"
# The four models src/env/ embeds; all must be there for a build.
need_xml=(half_cheetah.xml hopper.xml walker2d_v5.xml ant.xml)

have_all() {
    [ -f "$libdir/libmujoco.so.$mujoco_version" ] && [ -L "$libdir/libmujoco.so" ] || return 1
    local x
    for x in "${need_xml[@]}"; do [ -f "$assets/$x" ] || return 1; done
}

if have_all; then
    exit 0
fi

python="${PYTHON:-python3}"
if ! "$python" -m pip --version >/dev/null 2>&1; then
    # A fresh Debian machine has python3 without pip.
    sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    echo "setup-mujoco: installing python3-pip" >&2
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq python3-pip >/dev/null
fi

mkdir -p "$wheels"
# The wheel of mujoco is per interpreter and platform, but libmujoco.so inside
# is the same C library in all of them; the pinned version is what matters.
find_wheel() { find "$wheels" -maxdepth 1 -name "$1" | head -n 1; }
if [ -z "$(find_wheel "mujoco-$mujoco_version-*.whl")" ] || [ -z "$(find_wheel "gymnasium-$gym_version-*.whl")" ]; then
    echo "setup-mujoco: downloading mujoco==$mujoco_version and gymnasium==$gym_version wheels" >&2
    "$python" -m pip download --disable-pip-version-check --no-input -q --no-deps \
        -d "$wheels" "mujoco==$mujoco_version" "gymnasium==$gym_version"
fi
mujoco_whl="$(find_wheel "mujoco-$mujoco_version-*.whl")"
gym_whl="$(find_wheel "gymnasium-$gym_version-*.whl")"

# Extract with Python's zipfile: `unzip` is not on every machine.
"$python" - "$mujoco_whl" "$gym_whl" "$libdir" "$assets" "$mujoco_version" <<'EOF'
import os, shutil, sys, zipfile

mujoco_whl, gym_whl, libdir, assets, version = sys.argv[1:]
lib = f"libmujoco.so.{version}"
os.makedirs(libdir, exist_ok=True)
with zipfile.ZipFile(mujoco_whl) as z:
    # Written under a temporary name and renamed, so an interrupted run never
    # leaves a truncated library that looks complete.
    tmp = os.path.join(libdir, lib + ".part")
    with z.open(f"mujoco/{lib}") as src, open(tmp, "wb") as dst:
        shutil.copyfileobj(src, dst)
    os.chmod(tmp, 0o755)
    os.replace(tmp, os.path.join(libdir, lib))
link = os.path.join(libdir, "libmujoco.so")
if os.path.lexists(link):
    os.remove(link)
os.symlink(lib, link)

prefix = "gymnasium/envs/mujoco/assets/"
os.makedirs(assets, exist_ok=True)
with zipfile.ZipFile(gym_whl) as z:
    for name in z.namelist():
        if name.startswith(prefix) and name.endswith(".xml"):
            with z.open(name) as src, open(os.path.join(assets, name[len(prefix):]), "wb") as dst:
                shutil.copyfileobj(src, dst)
EOF

have_all || { echo "setup-mujoco: extraction incomplete under $deps" >&2; exit 1; }
echo "setup-mujoco: MuJoCo $mujoco_version in $libdir, Gymnasium $gym_version assets in $assets" >&2
