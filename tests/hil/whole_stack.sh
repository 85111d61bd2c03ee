#!/bin/sh
# Guest side of the whole-stack SocketCAN HIL test: the simulator and the autopilot as two
# processes on socketcan:vcan0 (a real kernel CAN interface in the qemu guest), in lockstep.
#
#   whole_stack.sh PYTHON MISSION OUT
#
# The autopilot loads MISSION (the first 15 m of the paper's first leg), enters AUTO and arms by
# itself (no ground station in the guest). The simulator starts at the leg's start and at
# 4 s simulated thruster 3's ESC goes offline (no thrust, no telemetry): the autopilot must
# detect it, re-allocate and finish the leg. Then, with the vehicle holding at the leg's end,
# vcan0 goes down (ip link set vcan0 down): every ESC's telemetry stops at once, a common-mode
# gap that must fail no thruster ("ESC telemetry lost on all thrusters"); vcan0 stays down a
# while, and once it is up again both processes must carry on ("ESC telemetry back after"),
# thruster 3 still failed, the others never failed, and the vehicle hold its position.
# Everything the test checks is in OUT: the processes' logs, the autopilot's log folder (its
# CAN log can.asc, events.csv), the simulator's truth.npz, and phases.log (when each phase
# began, wall clock).
#
# Waits are on the logs, never on the guest's speed (it is an emulated CPU): each phase waits
# for the line that ends the one before, up to a bound that ends the run with a message.
set -u
py=$1
mission=$2
out=$3
mkdir -p "$out"
phase() { echo "$(date +%s.%N) $*" >> "$out/phases.log"; }

# wait_for PATTERN FILE SECONDS: until grep finds PATTERN in FILE
wait_for() {
    n=0
    while ! grep -q "$1" "$2" 2>/dev/null; do
        n=$((n + 1))
        if [ "$n" -gt "$3" ]; then
            phase "timeout waiting for '$1' in $2"
            return 1
        fi
        sleep 1
    done
}

# numba reads its cache only from a directory it may write (its cache locator checks), and the
# host's tree is read-only here: the autopilot's compiled allocation kernel is read from a copy
# of the host's cache in the job folder (laid out as NUMBA_CACHE_DIR expects: the source
# folder's name and the SHA-1 of its path), so nothing is compiled under emulation.
kernel_dir=$(cd "$(dirname "$0")/../../autopilot" && pwd)
numba_cache="$out/numba-cache"
kernel_cache="$numba_cache/autopilot_$(printf %s "$kernel_dir" | sha1sum | cut -c1-40)"
mkdir -p "$kernel_cache"
cp "$kernel_dir"/__pycache__/priority_kernel.*.nb[ic] "$kernel_cache"/
export NUMBA_CACHE_DIR="$numba_cache"

phase start
"$py" -m autopilot --vehicle ukwial --can socketcan:vcan0 --lockstep \
    --params "$out/params.parm" --log-dir "$out/log" --gcs "udpout:127.0.0.1:14550" \
    --mission "$mission" --mode AUTO --arm \
    --set WPNAV_SPEED=150 > "$out/autopilot.log" 2>&1 &
autopilot=$!
"$py" -m sim_bridge --vehicle ukwial --can socketcan:vcan0 --lockstep --start 10,10,5,90 \
    --loop-rate 20 --fault 3:esc_offline@4 --startup-timeout 600 \
    --truth "$out/truth.npz" > "$out/simulator.log" 2>&1 &
simulator=$!

status=0
if wait_for "Thruster 3 failed" "$out/autopilot.log" 600 \
        && wait_for "Mission complete" "$out/autopilot.log" 600; then
    phase "vcan0 down"
    ip link set vcan0 down
    # lockstep steps on after 1 s without an answer, so simulated time passes slowly now: stay
    # down until the autopilot has seen the gap, and some seconds more (each a simulated step)
    wait_for "ESC telemetry lost on all thrusters" "$out/autopilot.log" 120 || status=1
    sleep 10
    ip link set vcan0 up
    phase "vcan0 up"
    wait_for "ESC telemetry back after" "$out/autopilot.log" 120 || status=1
    # hold a little longer on the thrusters that came through the gap
    sleep 10
    phase "recovered"
else
    status=1
fi
kill -TERM "$simulator" 2>/dev/null
wait "$simulator"
kill -TERM "$autopilot" 2>/dev/null
wait "$autopilot"
phase "stopped (status $status)"
exit $status
