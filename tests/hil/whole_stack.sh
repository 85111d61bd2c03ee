#!/bin/sh
# Guest side of the whole-stack SocketCAN HIL test: the simulator and the autopilot as two
# processes on socketcan:vcan0 (a real kernel CAN interface in the qemu guest), in lockstep.
#
#   whole_stack.sh PYTHON MISSION OUT
#
# The autopilot loads MISSION (the first 15 m of the paper's first leg), enters AUTO and arms by
# itself (no ground station in the guest); thruster fault detection re-admits a thruster after
# THR_FD_REC_TIME healthy (THR_FD_RECOVER 1). The simulator starts at the leg's start and at
# 4 s simulated thruster 3's ESC goes offline (no thrust, no telemetry): the autopilot must
# detect it, re-allocate and finish the leg. Then, with the vehicle holding at the leg's end,
# vcan0 goes down (ip link set vcan0 down) until every thruster's telemetry has stopped long
# enough for the autopilot to fail them; once vcan0 is up again both processes must carry on,
# the autopilot must re-admit every thruster but 3, and the vehicle hold its position.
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

phase start
"$py" -m autopilot --vehicle ukwial --can socketcan:vcan0 --lockstep \
    --params "$out/params.parm" --log-dir "$out/log" --gcs "udpout:127.0.0.1:14550" \
    --mission "$mission" --mode AUTO --arm \
    --set THR_FD_RECOVER=1 --set THR_FD_REC_TIME=1 --set WPNAV_SPEED=150 > "$out/autopilot.log" 2>&1 &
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
    # down until the autopilot has failed every thruster but 3 (60 s each at most), in whatever
    # order their telemetry timeouts come
    for thruster in 1 2 4 5 6; do
        wait_for "Thruster $thruster failed" "$out/autopilot.log" 60
    done
    ip link set vcan0 up
    phase "vcan0 up"
    for thruster in 1 2 4 5 6; do
        wait_for "Thruster $thruster back" "$out/autopilot.log" 300 || status=1
    done
    # hold a little longer on the recovered thrusters
    sleep 5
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
