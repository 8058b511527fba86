#!/usr/bin/env bash
# An aarch64 Python with a felis wheel installed, for QEMU's user mode to run on this machine:
#
#   scripts/aarch64-python.sh ROOT WHEEL
#
# ROOT/sysroot gets Debian's arm64 python3 and the libraries it and numpy need, unpacked from
# Debian's packages without installing them: apt keeps its arm64 package lists and downloads in
# ROOT/apt, not in this machine's state, so nothing changes outside ROOT. Then pip installs WHEEL
# and its dependencies as aarch64 wheels from PyPI into the sysroot's
# /usr/local/lib/python3.X/dist-packages, where that Python looks, as on a robot computer
# running Debian. ROOT is kept: the next run reuses its Debian packages and rliable's wheel.
set -euo pipefail
root=$1 wheel=$2
mkdir -p "$root" && root=$(cd "$root" && pwd)
apt_dir=$root/apt sysroot=$root/sysroot

# This machine's Debian sources, read for arm64 alone, with a package state of apt's own that is
# empty: apt downloads the named packages and all they depend on.
mkdir -p "$apt_dir/lists/partial" "$apt_dir/archives/partial"
: >"$apt_dir/status"
apt_options=(
  -o APT::Architecture=arm64 -o APT::Architectures::=arm64
  -o Dir::State::Lists="$apt_dir/lists" -o Dir::State::status="$apt_dir/status"
  -o Dir::Cache="$apt_dir" -o Dir::Cache::archives="$apt_dir/archives"
  -o Dir::Etc::SourceList=/dev/null -o Debug::NoLocking=1
  -o Acquire::IndexTargets::deb::DEP-11::DefaultEnabled=false
)
apt-get -qq "${apt_options[@]}" update
# libstdc++6: numpy's and MuJoCo's C++ runtime, which manylinux wheels take from the system.
apt-get -qq "${apt_options[@]}" --no-install-recommends --download-only -y install \
  python3 libstdc++6 >/dev/null

rm -rf "$sysroot" && mkdir -p "$sysroot"
for deb in "$apt_dir"/archives/*.deb; do dpkg -x "$deb" "$sysroot"; done
python=$(readlink "$sysroot/usr/bin/python3")  # python3.11 on Debian 12
run() { qemu-aarch64 -L "$sysroot" "$sysroot/usr/bin/$python" "$@"; }
py_version=$(run -c 'import sys; print("%d.%d" % sys.version_info[:2])')
glibc_minor=$(run -c 'import platform; print(platform.libc_ver()[1].split(".")[1])')

# pip, told the platform, takes wheels only, and its tags must be listed one by one: every
# manylinux glibc version from 2.17 to the sysroot's. rliable is published as source only: pure
# Python, so it is built into a wheel here (pip builds it on a robot computer, with no compiler).
platforms=(--platform manylinux2014_aarch64)
for minor in $(seq 17 "$glibc_minor"); do platforms+=(--platform "manylinux_2_${minor}_aarch64"); done
rliable=$(python3 -c 'import sys, zipfile
with zipfile.ZipFile(sys.argv[1]) as z:
    meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
    reqs = [l.split(":", 1)[1].split(";")[0].strip() for l in z.read(meta).decode().splitlines()
            if l.startswith("Requires-Dist: rliable")]
print(reqs[0])' "$wheel")
export PIP_ROOT_USER_ACTION=ignore  # root is the norm here: no warning
python3 -m pip wheel -q --no-deps --prefer-binary --find-links "$root/wheelhouse" -w "$root/wheelhouse" \
  "$rliable"  # once: --find-links finds it on the next runs
python3 -m pip install -q --no-compile --no-warn-conflicts \
  --target "$sysroot/usr/local/lib/python$py_version/dist-packages" --find-links "$root/wheelhouse" \
  --only-binary=:all: "${platforms[@]}" --implementation cp --python-version "$py_version" "$wheel"
