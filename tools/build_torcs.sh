#!/usr/bin/env bash
# Build the paper's TORCS headless: the reference implementation's own build, vtorcs-RL-color
# in github.com/ugo-nama-kun/gym_torcs (TORCS 1.3.x with the SCR `scr_server` robot, which
# listens on UDP 3101 + i for its car i and calls its client every 0.2 s), from source.
#
#   tools/build_torcs.sh GYM_TORCS PREFIX
#
# GYM_TORCS: a gym_torcs git directory (a bare one, such as a mirror, whose stored
#            snapshot may lack a few large 3D models) or a checkout holding vtorcs-RL-color/.
# PREFIX:    where TORCS is installed (bin/torcs, lib/torcs, share/games/torcs); its home/ is
#            TORCS's $HOME when run (its ~/.torcs with results and logs).
#
# Installs the Debian packages TORCS needs when some are missing (apt-get, as root), builds
# (3 to 8 minutes on 2 cores, as busy as they are; run it under `nice` beside other work),
# installs, writes a race (Aalborg, one scr_server car, 2 laps) and checks that `torcs -T`
# waits for a client.
# Environment: JOBS (default 1: the build's header export is not parallel-safe), KEEP_BUILD=1
# keeps the build folder, BUILD_LOG (default PREFIX/build.log).
set -euo pipefail

usage() { sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
[ $# -eq 2 ] || usage
src=$1
mkdir -p "$2"
prefix=$(cd "$2" && pwd)
here=$(cd "$(dirname "$0")" && pwd)
log=${BUILD_LOG:-$prefix/build.log}
: >"$log"
say() { echo "build_torcs: $*"; }
fail() {
  echo "build_torcs: $*" >&2
  echo "build_torcs: the build's output is in $log" >&2
  exit 1
}

# ---- 1. Debian packages: what vtorcs-RL-color's configure.in checks for ----------------------
# compilers; OpenGL, GLU and freeglut (linked even in text mode); X11 and its extensions; PLIB
# (scene graph, sound, utilities); OpenAL and ALUT (sound); zlib and libpng (textures).
packages=(build-essential libgl-dev libglu1-mesa-dev freeglut3-dev libx11-dev libxext-dev
          libice-dev libsm-dev libxt-dev libxi-dev libxmu-dev libxxf86vm-dev libxrender-dev
          libxrandr-dev libplib-dev libopenal-dev libalut-dev zlib1g-dev libpng-dev)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  [ "$(id -u)" -eq 0 ] || fail "missing Debian packages (install them as root): ${missing[*]}"
  say "installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >>"$log" 2>&1 || fail "apt-get update failed"
  apt-get install -y -q "${missing[@]}" >>"$log" 2>&1 || fail "apt-get install failed"
fi

# ---- 2. The source: vtorcs-RL-color, from a checkout or written out of a git directory --------
work=$(mktemp -d "${TMPDIR:-/tmp}/build_torcs.XXXXXX")
cleanup() {
  if [ "${KEEP_BUILD:-0}" = 1 ]; then say "build folder kept: $work"; else rm -rf "$work"; fi
}
trap cleanup EXIT
tree=$work/vtorcs-RL-color
if [ -d "$src/vtorcs-RL-color" ]; then
  commit="checkout $(git -C "$src" rev-parse --short HEAD 2>/dev/null || echo "(not git)")"
  cp -a "$src/vtorcs-RL-color" "$tree"
elif git --git-dir "$src" rev-parse --verify -q HEAD >/dev/null; then
  commit="commit $(git --git-dir "$src" rev-parse --short HEAD)"
  say "writing vtorcs-RL-color of $commit from $src"
  python3 "$here/git_extract.py" "$src" vtorcs-RL-color "$work" >>"$log" \
    || fail "could not read vtorcs-RL-color from the git directory $src"
else
  fail "$src is neither a gym_torcs checkout (no vtorcs-RL-color/ in it) nor a git directory"
fi
[ -x "$tree/configure" ] || fail "$tree/configure missing: is $src really gym_torcs?"
cd "$tree"
# The car's texture may be one of the blobs a snapshot lacks; the scr_server robot ships the
# same file for each of its cars, and the car's model refers to the one in data/cars.
car_texture=data/cars/models/car1-trb1/car1-trb1.rgb
[ -s "$car_texture" ] || cp src/drivers/scr_server/1/car1-trb1.rgb "$car_texture"

# ---- 3. Configure and build -------------------------------------------------------------------
# TORCS 1.3 is C++98. Today's g++ compiles it as C++17 by default, where <cmath> no longer
# leaves the C macro isnan in the global namespace, and olethros's geometry.cpp calls it so: the
# build stops there, before scr_server. -std=gnu++98 is the one flag it needs. An explicit
# CFLAGS/CXXFLAGS replaces configure's "-g -O2" (no debug information); configure
# adds -Wall -fPIC -fno-strict-aliasing -O2 to them itself (modules and robots are shared objects).
export CFLAGS="-O2"
export CXXFLAGS="-O2 -std=gnu++98"
say "configure, make (JOBS=${JOBS:-1}), make install, make datainstall into $prefix; log: $log"
start=$SECONDS
./configure --prefix="$prefix" >>"$log" 2>&1 || fail "configure failed"
make -j "${JOBS:-1}" >>"$log" 2>&1 || fail "make failed"
make install >>"$log" 2>&1 || fail "make install failed"
make datainstall >>"$log" 2>&1 || fail "make datainstall failed"
say "built in $((SECONDS - start)) s"

# ---- 4. The race text mode runs, and a check that it starts ----------------------------------
# `torcs -T` runs the Quick Race of PREFIX/share/games/torcs/config/raceman/quickrace.xml,
# read from there (not from the copy TORCS's start-up script keeps in ~/.torcs): Aalborg and
# one scr_server car here; benchmarks/real_torcs.py rewrites it for each of its races.
race=$prefix/share/games/torcs/config/raceman/quickrace.xml
[ -d "$prefix/share/games/torcs/tracks/road/aalborg" ] || fail "Aalborg was not installed"
[ -e "$prefix/lib/torcs/drivers/scr_server/scr_server.so" ] || fail "scr_server was not built"
cat >"$race" <<'XML'
<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<!-- Written by tools/build_torcs.sh: Aalborg, one scr_server car (UDP 3101), 2 laps. -->
<params name="Quick Race">
  <section name="Header">
    <attstr name="name" val="Quick Race"/>
    <attnum name="priority" val="10"/>
  </section>
  <section name="Tracks">
    <attnum name="maximum number" val="1"/>
    <section name="1">
      <attstr name="name" val="aalborg"/>
      <attstr name="category" val="road"/>
    </section>
  </section>
  <section name="Races">
    <section name="1"><attstr name="name" val="Quick Race"/></section>
  </section>
  <section name="Quick Race">
    <attnum name="distance" unit="km" val="0"/>
    <attstr name="type" val="race"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="display mode" val="results only"/>
    <attstr name="display results" val="no"/>
    <attstr name="restart" val="yes"/>
    <attnum name="laps" val="2"/>
  </section>
  <section name="Drivers">
    <attnum name="maximum number" val="40"/>
    <attnum name="focused idx" val="0"/>
    <attstr name="focused module" val="scr_server"/>
    <section name="1">
      <attnum name="idx" val="0"/>
      <attstr name="module" val="scr_server"/>
    </section>
  </section>
</params>
XML
mkdir -p "$prefix/home"
echo "$commit" >"$prefix/gym_torcs_commit"      # what was built (benchmarks/real_torcs.py says)

# Start it once, in a process group of its own (job control: the torcs script and its
# torcs-bin), and end that group whatever happens.
check_log=$prefix/home/build-check.log
set -m
# stdbuf: TORCS's output line by line (a file gets it in blocks, "Waiting" among the last)
(cd "$prefix/home" && HOME=$prefix/home exec stdbuf -oL "$prefix/bin/torcs" -T \
   >"$check_log" 2>&1) &
torcs_pid=$!
set +m
stop_torcs() {
  kill -KILL -- "-$torcs_pid" 2>/dev/null || true
  wait "$torcs_pid" 2>/dev/null || true
}
trap 'stop_torcs; cleanup' EXIT
ready=0
for _ in $(seq 300); do
  if grep -q "Waiting for request" "$check_log" 2>/dev/null; then ready=1; break; fi
  kill -0 "$torcs_pid" 2>/dev/null || break
  sleep 0.1
done
stop_torcs
[ "$ready" = 1 ] || fail "torcs -T did not wait for an SCR client within 30 s; see $check_log"
say "ok: $prefix/bin/torcs -T waits for an SCR client on UDP 3101 (a race of Aalborg)"
