#!/usr/bin/env bash
# A Slurm "cluster" on this one machine, for tests and for trying `cranio build --slurm`
# (issue #34). Run as root on Debian/Ubuntu.
#
#   scripts/slurm-local.sh            # one node, "localhost"
#   scripts/slurm-local.sh --nodes 3  # three node names n1..n3 on this host (a simulated cluster)
#   scripts/slurm-local.sh --install  # also apt-get install slurmctld slurmd slurm-client munge
#   scripts/slurm-local.sh --stop     # stop the daemons this script started
#
# munged runs as user munge; slurm.conf has accounting off (use squeue / scontrol, not sacct).
# Waits until `sinfo` reports every node idle; exits non-zero with the reason otherwise.
set -euo pipefail

nodes=1
install=0
stop=0
while [ $# -gt 0 ]; do
    case "$1" in
    --nodes) nodes="$2"; shift 2 ;;
    --install) install=1; shift ;;
    --stop) stop=1; shift ;;
    *) echo "slurm-local.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
case "$nodes" in
'' | *[!0-9]*) echo "slurm-local.sh: --nodes must be a positive number" >&2; exit 2 ;;
esac
[ "$nodes" -ge 1 ] || { echo "slurm-local.sh: --nodes must be ≥ 1" >&2; exit 2; }

state=/var/lib/cranio-slurm
conf_dir=/etc/slurm

stop_daemons() {
    for f in "$state"/*.pid; do
        [ -e "$f" ] || continue
        pid="$(cat "$f")"
        kill "$pid" 2>/dev/null || true
        rm -f "$f"
    done
}

if [ "$stop" = 1 ]; then
    stop_daemons
    exit 0
fi

if [ "$install" = 1 ] && ! command -v slurmctld >/dev/null 2>&1; then
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
        --no-install-recommends slurmctld slurmd slurm-client munge; } >/dev/null 2>&1 || {
        echo "slurm-local.sh: apt-get install slurmctld slurmd slurm-client munge failed" >&2
        exit 1
    }
fi
for tool in slurmctld slurmd sinfo munged; do
    command -v "$tool" >/dev/null 2>&1 || {
        echo "slurm-local.sh: $tool not found (run with --install)" >&2
        exit 1
    }
done

stop_daemons
mkdir -p "$state" "$conf_dir" /run/munge /var/spool/slurmctld /var/spool/slurmd /var/log/slurm
chown munge:munge /run/munge
chown slurm:slurm /var/spool/slurmctld /var/log/slurm 2>/dev/null || true
if [ ! -s /etc/munge/munge.key ]; then
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    chown munge:munge /etc/munge/munge.key
    chmod 400 /etc/munge/munge.key
fi
if ! pgrep -u munge -x munged >/dev/null 2>&1; then
    runuser -u munge -- munged --force
fi

cpu_fields="$(slurmd -C | head -1 | sed -E 's/^NodeName=[^ ]+ //; s/ *$//')"
# Each simulated node gets all CPUs (they share them) but a share of the memory.
memory="$(sed -nE 's/.*RealMemory=([0-9]+).*/\1/p' <<<"$cpu_fields")"
cpu_fields="$(sed -E 's/ ?RealMemory=[0-9]+//' <<<"$cpu_fields")"
{
    echo "ClusterName=cranio-local"
    echo "SlurmctldHost=localhost"
    echo "SlurmUser=root"
    echo "SlurmdUser=root"
    echo "AuthType=auth/munge"
    echo "ProctrackType=proctrack/linuxproc"
    echo "TaskPlugin=task/none"
    echo "SelectType=select/cons_tres"
    echo "SelectTypeParameters=CR_Core_Memory"
    echo "SchedulerParameters=batch_sched_delay=0,sched_min_interval=0"
    echo "AccountingStorageType=accounting_storage/none"
    echo "JobAcctGatherType=jobacct_gather/none"
    echo "ReturnToService=2"
    echo "StateSaveLocation=/var/spool/slurmctld"
    echo "SlurmdSpoolDir=/var/spool/slurmd/%n"
    echo "SlurmctldPidFile=$state/slurmctld.pid"
    echo "SlurmdPidFile=$state/slurmd-%n.pid"
    echo "SlurmctldLogFile=/var/log/slurm/slurmctld.log"
    echo "SlurmdLogFile=/var/log/slurm/slurmd-%n.log"
    echo "MaxArraySize=1001"
    if [ "$nodes" = 1 ]; then
        echo "NodeName=localhost NodeAddr=127.0.0.1 $cpu_fields RealMemory=$memory State=UNKNOWN"
        echo "PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP"
    else
        share=$((memory / nodes))
        for i in $(seq 1 "$nodes"); do
            echo "NodeName=n$i NodeHostname=localhost NodeAddr=127.0.0.1 Port=$((17000 + i)) $cpu_fields RealMemory=$share State=UNKNOWN"
        done
        echo "PartitionName=debug Nodes=n[1-$nodes] Default=YES MaxTime=INFINITE State=UP"
    fi
} >"$conf_dir/slurm.conf"

slurmctld
if [ "$nodes" = 1 ]; then
    mkdir -p /var/spool/slurmd/localhost
    slurmd -N localhost
else
    for i in $(seq 1 "$nodes"); do
        mkdir -p "/var/spool/slurmd/n$i"
        slurmd -N "n$i"
    done
fi

# Wait for every node to report idle (about 15 s after a fresh start).
for _ in $(seq 1 120); do
    states="$(sinfo -h -N -o '%t' 2>/dev/null | sort -u | tr '\n' ' ')"
    if [ "$states" = "idle " ]; then
        echo "slurm-local.sh: $nodes node(s) idle"
        exit 0
    fi
    sleep 0.5
done
echo "slurm-local.sh: nodes not idle after 60 s (sinfo: ${states:-no answer}); see /var/log/slurm/" >&2
exit 1
