#!/usr/bin/env python3
"""CPU seconds of a process session, sampled until it ends or a file appears.

    cpu-watch.py SID STOPFILE OUT.json

Sums user + system time (/proc/PID/stat) over the live processes of
session SID once a second, keeps the highest total seen and writes it to
OUT.json when STOPFILE exists or the session is gone. Used by
scripts/bench-console.sh for the browser's share of the machine.
"""
import json
import os
import sys
import time

sid, stopfile, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
tick = os.sysconf("SC_CLK_TCK")
best, per = 0.0, {}


def sample():
    total, alive = 0.0, False
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        # the command name may hold spaces: fields start after its ')'
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[3]) != sid:
            continue
        alive = True
        cpu = (int(fields[11]) + int(fields[12])) / tick
        per[pid] = max(per.get(pid, 0.0), cpu)
        total += cpu
    return alive


while True:
    alive = sample()
    # processes that ended keep their last reading
    best = max(best, sum(per.values()))
    if not alive or os.path.exists(stopfile):
        break
    time.sleep(1.0)
with open(out, "w") as f:
    json.dump({"cpu_s": round(best, 2), "processes": len(per)}, f)
