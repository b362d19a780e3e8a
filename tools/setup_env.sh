# Sourced by tools/demo and tools/test: installs what a fresh Debian 12 machine lacks and
# configures + builds the release preset. Idempotent: a second run installs and rebuilds nothing.
VX_PACKAGES=(cmake ninja-build g++ pkg-config libtbb-dev libhdf5-dev hdf5-tools libzstd-dev zlib1g-dev
  doctest-dev libcli11-dev nlohmann-json3-dev libpng-dev libexpat1-dev libopenmpi-dev openmpi-bin
  python3-numpy python3-h5py python3-zstandard python3-matplotlib
  clang-14 libclang-rt-14-dev) # clang: the libFuzzer targets (tools/fuzz, the fuzz preset)

vx_install_packages() {
  local missing=()
  for p in "${VX_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  if [ "$(id -u)" -ne 0 ]; then
    echo "voxstream needs these Debian packages; install them with:" >&2
    echo "  sudo apt-get update && sudo apt-get install -y ${missing[*]}" >&2
    exit 1
  fi
  echo "installing: ${missing[*]}" >&2
  apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
}

vx_build() {
  local preset=${1:-release}
  local jobs=${VX_JOBS:-$(nproc)}
  cmake --preset "$preset" >/dev/null && cmake --build --preset "$preset" -j "$jobs"
}
