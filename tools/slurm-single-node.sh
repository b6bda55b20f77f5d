#!/usr/bin/env bash
# Starts a private single-node Slurm (slurmctld + slurmd, munge auth) for the Slurm executor test.
# Usage: tools/slurm-single-node.sh start|stop DIR
# Installs Debian's slurm-wlm and munge when they are missing (needs root and apt). Prints the
# SLURM_CONF path on success; every failure is one line on stderr and exit status 1.
set -euo pipefail
cmd=${1:?start|stop}; dir=${2:?state directory}
mkdir -p "$dir"; dir=$(cd "$dir" && pwd)
fail() { echo "slurm-single-node: $*" >&2; exit 1; }
if [ "$cmd" = stop ]; then
  # TERM, then up to 10 s for each daemon to exit, then KILL: nothing outlives the test.
  pids=()
  for p in slurmd slurmctld munged; do
    if [ -f "$dir/$p.pid" ]; then pid=$(cat "$dir/$p.pid"); kill "$pid" 2>/dev/null && pids+=("$pid"); rm -f "$dir/$p.pid"; fi
  done
  for pid in "${pids[@]}"; do
    for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -9 "$pid" 2>/dev/null || true
  done
  exit 0
fi
if ! command -v sbatch >/dev/null || ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  [ "$(id -u)" = 0 ] || fail "slurm-wlm and munge are not installed and this is not root (apt-get install slurm-wlm munge)"
  command -v apt-get >/dev/null || fail "slurm-wlm and munge are not installed and apt-get is unavailable"
  (DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends slurm-wlm munge >"$dir/apt.log" 2>&1 ||
   { DEBIAN_FRONTEND=noninteractive apt-get update -q >>"$dir/apt.log" 2>&1 &&
     DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends slurm-wlm munge >>"$dir/apt.log" 2>&1; }) ||
    fail "apt-get install slurm-wlm munge failed; see $dir/apt.log"
fi
host=$(hostname -s)
# Ports derived from the state directory, so private clusters of different checkouts coexist.
port=$(( 20000 + ($(printf '%s' "$dir" | cksum | cut -d' ' -f1) % 20000) * 2 ))
cpus=$(nproc)
mem=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 512 ))
mkdir -p "$dir/state" "$dir/spool" "$dir/log" "$dir/munge"
# munge: a private key and socket so nothing system-wide is touched.
if [ ! -f "$dir/munge/munge.key" ]; then
  dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
  chmod 600 "$dir/munge/munge.key"
fi
sock="$dir/munge/munge.socket"
if ! [ -S "$sock" ] || ! munge -n -S "$sock" >/dev/null 2>&1; then
  munged --force -S "$sock" --key-file="$dir/munge/munge.key" --pid-file="$dir/munged.pid" \
    --log-file="$dir/log/munged.log" --seed-file="$dir/munge/munge.seed" 2>"$dir/log/munged.err" ||
    fail "munged did not start; see $dir/log/munged.err"
fi
cat >"$dir/slurm.conf" <<CONF
ClusterName=bppo-test
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$sock
CredType=cred/munge
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldPort=$port
SlurmdPort=$((port + 1))
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc=$dir/jobcomp.txt
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$dir/slurm.conf"
if ! scontrol ping >/dev/null 2>&1 || ! scontrol ping | grep -q UP; then
  for p in slurmd slurmctld; do [ -f "$dir/$p.pid" ] && kill "$(cat "$dir/$p.pid")" 2>/dev/null || true; done
  slurmctld -f "$SLURM_CONF" >"$dir/log/slurmctld.out" 2>&1 || fail "slurmctld did not start; see $dir/log/slurmctld.log"
  slurmd -f "$SLURM_CONF" >"$dir/log/slurmd.out" 2>&1 || fail "slurmd did not start; see $dir/log/slurmd.log"
fi
for _ in $(seq 1 60); do
  if sinfo -h -o %T 2>/dev/null | grep -Eq '^(idle|mixed|allocated)'; then echo "$SLURM_CONF"; exit 0; fi
  sleep 1
done
fail "the node did not become idle in 60 s: $(tail -n 2 "$dir/log/slurmctld.log" "$dir/log/slurmd.log" 2>/dev/null | tr '\n' ' ')"
