#!/usr/bin/env bash
# A one-node Slurm on this machine for the tests marked `slurm` (as root on Debian).
#
# Does nothing when a Slurm already answers (`sinfo`). Otherwise: installs Debian's
# slurm-wlm and munge if absent, writes a minimal slurm.conf (this host with its cores and
# memory, proctrack/linuxproc, task/none, select/cons_tres, no accounting), starts munged,
# slurmctld and slurmd, and waits until the node is idle. Exit 0: a Slurm answers; exit 1:
# it could not be started (the reason on stderr). Run it again at any time.
#
#   sudo tests/cluster/slurm_up.sh [--restart]     # then: .venv/bin/pytest -m slurm
set -euo pipefail

say() { echo "slurm_up: $*" >&2; }

if [ "${1:-}" != "--restart" ] && command -v sinfo >/dev/null \
        && timeout 10 sinfo -h -o %T 2>/dev/null | grep -qE 'idle|mix|alloc'; then
    say "a Slurm answers already (--restart writes the config again and restarts it)"; exit 0
fi
if [ "$(id -u)" != 0 ]; then say "needs root to install and start Slurm"; exit 1; fi
if [ ! -r /etc/debian_version ]; then say "written for Debian's packages"; exit 1; fi

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    say "installing slurm-wlm and munge"
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -q slurm-wlm munge >/dev/null 2>&1 \
        || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q slurm-wlm munge >/dev/null; }
fi

host=$(hostname -s)
# CPUs the node offers: 4 per core by default (SLURM_UP_CPUS sets it), so that the tests' jobs,
# which mostly wait, run side by side instead of queueing on a 2-core machine; the workers
# pin themselves only to cores that are free (sweep.engine.workers.claim_core)
cpus=${SLURM_UP_CPUS:-$(( 4 * $(nproc) ))}
# memory Slurm may hand out: all but 1 GiB, in MB
mem=$(awk '/MemTotal/ {m = int($2 / 1024) - 1024; print (m > 1024 ? m : 1024)}' /proc/meminfo)

mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge
cat > /etc/slurm/slurm.conf <<EOF
# written by tests/cluster/slurm_up.sh: one node, no accounting
ClusterName=magpend
SlurmctldHost=${host}(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
# ended jobs stay visible to squeue for 5 minutes (their state: CANCELLED, TIMEOUT, ...)
MinJobAge=300
KillWait=5
OverTimeLimit=0
SlurmdParameters=config_overrides
NodeName=${host} NodeAddr=127.0.0.1 CPUs=${cpus} Boards=1 SocketsPerBoard=1 CoresPerSocket=${cpus} ThreadsPerCore=1 RealMemory=${mem} State=UNKNOWN
PartitionName=debug Nodes=${host} Default=YES MaxTime=INFINITE State=UP
EOF

if [ ! -s /etc/munge/munge.key ]; then
    mkdir -p /etc/munge
    if command -v mungekey >/dev/null; then mungekey --create --keyfile=/etc/munge/munge.key --force
    else dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none; fi
fi
chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge 2>/dev/null || true
chmod 0400 /etc/munge/munge.key
chmod 0755 /run/munge
if ! pgrep -x munged >/dev/null; then
    runuser -u munge -- /usr/sbin/munged || { say "munged did not start"; exit 1; }
fi

pkill -x slurmd 2>/dev/null || true
pkill -x slurmctld 2>/dev/null || true
sleep 0.5
/usr/sbin/slurmctld -c || { say "slurmctld did not start (/var/log/slurm/slurmctld.log)"; exit 1; }
/usr/sbin/slurmd -c || { say "slurmd did not start (/var/log/slurm/slurmd.log)"; exit 1; }

for _ in $(seq 1 60); do
    state=$(timeout 5 sinfo -h -n "$host" -o %T 2>/dev/null || true)
    case "$state" in
        idle*|mix*|alloc*) say "node $host is $state ($cpus CPUs, $mem MB)"; exit 0 ;;
        down*|drain*) scontrol update nodename="$host" state=resume 2>/dev/null || true ;;
    esac
    sleep 1
done
say "the node did not become idle within 60 s (state: ${state:-none}; /var/log/slurm/)"
exit 1
