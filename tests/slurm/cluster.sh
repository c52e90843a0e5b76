#!/usr/bin/env bash
# A real, single-node SLURM cluster on this machine, for tests/slurm.rs and .ci/run.
#
#   tests/slurm/cluster.sh start    # bring it up (idempotent); prints `export SLURM_CONF=...`
#   tests/slurm/cluster.sh status   # daemons and sinfo; exit 0 only if the node answers
#   tests/slurm/cluster.sh stop     # stop the daemons this script started (idempotent)
#   tests/slurm/cluster.sh env      # just print `export SLURM_CONF=...`
#
# Use it as `eval "$(tests/slurm/cluster.sh start)"`: stdout carries only the export line,
# every message goes to stderr.
#
# Needs the Debian packages `slurm-wlm` and `munge` (.ci/run installs them:
# `apt-get install -y --no-install-recommends slurm-wlm munge`) and root: slurmd has to
# run jobs as the submitting user, and the system munged owns /etc/munge and /run/munge.
#
# Settings (environment):
#   GRANAVA_SLURM_DIR        state directory: slurm.conf, logs, spool, pid files
#                            [/tmp/granava-slurm]
#   GRANAVA_SLURM_CTLD_PORT  slurmctld port [6817]   (change both if a real SLURM runs here)
#   GRANAVA_SLURM_SLURMD_PORT slurmd port   [6818]
#   GRANAVA_SLURM_TIMEOUT    seconds to wait for the node to become idle [90]
#
# Pitfalls met while making this work (Debian 12, slurm 22.05, munge 0.5.15, in a container
# without systemd):
#  * No systemd here, so the packages' postinst neither starts munged nor creates /run/munge.
#    munged needs /run/munge to exist, be owned by the `munge` user and NOT be writable by
#    group/other (it refuses to start otherwise: "Socket is insecure"); clients need it
#    traversable (0755). The key must be owned by munge and mode 0400/0600.
#  * munged must run as the munge user (it refuses root without --force), so it is started
#    with `runuser -u munge`.
#  * cgroup plugins (proctrack/cgroup, task/cgroup, jobacct_gather/cgroup) fail in
#    containers whose /sys/fs/cgroup is not delegated: we use proctrack/linuxproc and
#    task/none, so no cgroup.conf is needed. The price: no CPU binding and no memory
#    enforcement, so a job sees every core (the sbatch scripts set RAYON_NUM_THREADS).
#  * No slurmdbd: accounting_storage/none and jobacct_gather/none, hence no `sacct`; poll
#    `scontrol show job ID` instead (records are kept MinJobAge seconds after the end).
#  * The hostname may not resolve to a reachable address, so the controller and the node
#    are given 127.0.0.1 explicitly (SlurmctldHost=NAME(127.0.0.1), NodeAddr=127.0.0.1).
#  * `slurmd -C` prints the NodeName line plus an `UpTime=` line; only the first is kept.
#    SlurmdParameters=config_overrides stops the node being drained if what slurmd
#    detects at registration differs slightly from that line (memory, mostly).
#  * Daemons started from a test must not keep the caller's stdout/stderr pipes open
#    (Command::output() would wait forever): they are started with setsid and their
#    output redirected to log files in the state directory.
#  * The script holds a lock (flock on fd 9) while it works; the daemons are started with
#    9>&- or they would inherit it and every later call would wait for the lock forever.
#  * A daemon killed with SIGKILL whose parent does not reap it stays a zombie and
#    `kill -0` still succeeds: alive() also reads the state in /proc/PID/stat.
#  * Harmless log noise: "mpi/pmix_v4: can not load PMIx library" (pmix is not installed)
#    and "Could not open ... state file" on the first start.
#  * The plugstack.conf of /etc/slurm is not read: -f points at our own slurm.conf and
#    PlugStackConfig defaults to the directory of that file.
set -euo pipefail

STATE="${GRANAVA_SLURM_DIR:-/tmp/granava-slurm}"
CTLD_PORT="${GRANAVA_SLURM_CTLD_PORT:-6817}"
SLURMD_PORT="${GRANAVA_SLURM_SLURMD_PORT:-6818}"
TIMEOUT="${GRANAVA_SLURM_TIMEOUT:-90}"
CONF="$STATE/slurm.conf"
MUNGE_SOCKET=/run/munge/munge.socket.2

log() { echo "cluster.sh: $*" >&2; }
die() {
    echo "cluster.sh: ERROR: $*" >&2
    exit 1
}

need() {
    local missing=()
    for t in "$@"; do command -v "$t" >/dev/null 2>&1 || missing+=("$t"); done
    if ((${#missing[@]})); then
        die "missing ${missing[*]}: install the Debian packages with" \
            "'apt-get install -y --no-install-recommends slurm-wlm munge'"
    fi
}

alive() { # alive PIDFILE: the process in the pid file is running (and not a zombie)
    local pid st
    [[ -s "$1" ]] || return 1
    pid="$(cat "$1" 2>/dev/null)" || return 1
    [[ "$pid" =~ ^[0-9]+$ ]] && kill -0 "$pid" 2>/dev/null || return 1
    # A killed daemon whose parent (here often a container's init) does not reap it stays a
    # zombie, and kill -0 still succeeds on it.
    st="$(awk '{print $3}' "/proc/$pid/stat" 2>/dev/null || true)"
    [[ "$st" != Z && "$st" != X ]]
}

kill_pidfile() { # kill_pidfile FILE NAME: TERM, wait up to 10 s, then KILL
    local f="$1" name="$2" pid
    if alive "$f"; then
        pid="$(cat "$f")"
        log "stopping $name (pid $pid)"
        kill "$pid" 2>/dev/null || true
        for _ in $(seq 1 50); do
            alive "$f" || break
            sleep 0.2
        done
        if alive "$f"; then
            log "$name did not stop, sending SIGKILL"
            kill -9 "$pid" 2>/dev/null || true
        fi
    fi
    rm -f "$f"
}

munge_ok() {
    munge -n -S "$MUNGE_SOCKET" </dev/null 2>/dev/null | unmunge -S "$MUNGE_SOCKET" >/dev/null 2>&1
}

start_munge() {
    if munge_ok; then
        log "munged already answers on $MUNGE_SOCKET"
        return
    fi
    [[ "$(id -u)" == 0 ]] || die "munged is not running and starting it needs root"
    id munge >/dev/null 2>&1 || die "no 'munge' user: is the munge package installed?"
    install -d -o munge -g munge -m 0700 /etc/munge /var/log/munge
    install -d -o munge -g munge -m 0711 /var/lib/munge
    # The socket directory: owned by munge, not group/other-writable, traversable.
    install -d -o munge -g munge -m 0755 /run/munge
    if [[ ! -s /etc/munge/munge.key ]]; then
        log "creating /etc/munge/munge.key"
        if command -v mungekey >/dev/null 2>&1; then
            mungekey --create --keyfile=/etc/munge/munge.key
        else
            dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
        fi
    fi
    chown munge:munge /etc/munge/munge.key
    chmod 0400 /etc/munge/munge.key
    # A munged killed without cleanup leaves its pid file; it then refuses to start.
    if [[ -e /run/munge/munged.pid ]] && ! alive /run/munge/munged.pid; then
        rm -f /run/munge/munged.pid
    fi
    log "starting munged"
    # munged forks into the background itself; setsid and the redirections keep it off the
    # caller's terminal and pipes.
    setsid runuser -u munge -- /usr/sbin/munged </dev/null >>"$STATE/munged.out" 2>&1 9>&- ||
        die "munged failed to start: $(tail -n 5 "$STATE/munged.out" /var/log/munge/munged.log 2>/dev/null)"
    for _ in $(seq 1 50); do
        munge_ok && break
        sleep 0.2
    done
    munge_ok || die "munged started but does not answer: $(tail -n 5 /var/log/munge/munged.log 2>/dev/null)"
    cp /run/munge/munged.pid "$STATE/munged.pid" # so that `stop` stops only a munged we started
}

write_conf() {
    local host node
    host="$(hostname -s 2>/dev/null || hostname)"
    # `slurmd -C` prints "NodeName=... CPUs=... RealMemory=..." and then "UpTime=...".
    node="$(slurmd -C | grep '^NodeName=' | head -n 1)"
    [[ -n "$node" ]] || die "'slurmd -C' printed no NodeName line"
    node="${node%%UpTime=*}"
    cat >"$CONF" <<EOF
# Written by tests/slurm/cluster.sh: a single-node test cluster, no accounting.
ClusterName=granava-test
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
# No cgroups: they fail in containers without a delegated cgroup tree.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
ReturnToService=2
MailProg=/bin/true
SlurmdParameters=config_overrides
# Keep finished jobs visible to \`scontrol show job\` for 10 minutes.
MinJobAge=600
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/spool
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=$STATE/slurmctld.log
SlurmdLogFile=$STATE/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
$node NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
}

node_state() {
    SLURM_CONF="$CONF" timeout 10 sinfo -h -N -o '%t' 2>/dev/null | head -n 1
}

wait_idle() {
    local t0 st=""
    t0=$(date +%s)
    while (($(date +%s) - t0 < TIMEOUT)); do
        st="$(node_state || true)"
        case "$st" in
        idle | mix | alloc | comp) return 0 ;;
        esac
        alive "$STATE/slurmctld.pid" || break
        alive "$STATE/slurmd.pid" || break
        sleep 0.5
    done
    {
        echo "cluster.sh: ERROR: the node did not become idle within ${TIMEOUT}s (sinfo state: '${st:-no answer}')"
        alive "$STATE/slurmctld.pid" || echo "  slurmctld is not running"
        alive "$STATE/slurmd.pid" || echo "  slurmd is not running"
        SLURM_CONF="$CONF" timeout 10 scontrol show node 2>&1 | sed 's/^/  /' || true
        for f in slurmctld.log slurmctld.out slurmd.log slurmd.out; do
            [[ -s "$STATE/$f" ]] || continue
            echo "---- tail of $STATE/$f"
            tail -n 25 "$STATE/$f"
        done
    } >&2
    return 1
}

node_usable() { # the node answers as usable within a few seconds
    for _ in 1 2 3 4 5; do
        case "$(node_state || true)" in
        idle | mix | alloc | comp) return 0 ;;
        esac
        sleep 1
    done
    return 1
}

daemons_alive() { alive "$STATE/slurmctld.pid" && alive "$STATE/slurmd.pid"; }

stop_slurm() {
    kill_pidfile "$STATE/slurmd.pid" slurmd
    kill_pidfile "$STATE/slurmctld.pid" slurmctld
}

cmd_start() {
    need munge unmunge munged slurmctld slurmd sinfo sbatch scontrol setsid runuser
    if daemons_alive && node_usable; then
        log "already running"
        echo "export SLURM_CONF=$CONF"
        return
    fi
    [[ "$(id -u)" == 0 ]] || die "starting the test cluster needs root (slurmd runs jobs as their user)"
    stop_slurm # leftovers of a half-started or crashed cluster
    start_munge
    # A fresh cluster each start: no stale jobs or node states from an earlier run.
    rm -rf "$STATE/ctld" "$STATE/spool"
    mkdir -p "$STATE/ctld" "$STATE/spool"
    write_conf
    local t0
    t0=$(date +%s)
    log "starting slurmctld and slurmd (conf $CONF, logs in $STATE)"
    # 9>&-: the daemons must not inherit the lock of this script.
    setsid slurmctld -D -f "$CONF" </dev/null >"$STATE/slurmctld.out" 2>&1 9>&- &
    echo $! >"$STATE/slurmctld.pid"
    # slurmd registers with the controller; give the controller a moment to listen.
    for _ in $(seq 1 50); do
        SLURM_CONF="$CONF" timeout 5 scontrol ping >/dev/null 2>&1 && break
        alive "$STATE/slurmctld.pid" || break
        sleep 0.2
    done
    setsid slurmd -D -f "$CONF" </dev/null >"$STATE/slurmd.out" 2>&1 9>&- &
    echo $! >"$STATE/slurmd.pid"
    if ! wait_idle; then
        stop_slurm
        exit 1
    fi
    log "node idle after $(($(date +%s) - t0)) s"
    echo "export SLURM_CONF=$CONF"
}

cmd_stop() {
    stop_slurm
    if [[ -e "$STATE/munged.pid" ]]; then
        kill_pidfile "$STATE/munged.pid" munged
        rm -f /run/munge/munged.pid
    fi
    log "stopped"
}

cmd_status() {
    local rc=0
    for d in slurmctld slurmd munged; do
        if alive "$STATE/$d.pid"; then
            log "$d running (pid $(cat "$STATE/$d.pid"))"
        elif [[ $d == munged ]] && munge_ok; then
            log "munged running (not started by this script)"
        else
            log "$d not running"
            rc=1
        fi
    done
    if [[ -e "$CONF" ]] && SLURM_CONF="$CONF" timeout 10 sinfo >&2; then
        echo "export SLURM_CONF=$CONF"
    else
        rc=1
    fi
    return $rc
}

case "${1:-}" in
start | stop) [[ "$(id -u)" == 0 ]] || die "'$1' needs root (slurmd runs jobs as their user; munged's files are root's)" ;;
esac
mkdir -p "$STATE"
# One start/stop at a time: the two tests of tests/slurm.rs, or CI and a test, may race.
exec 9>"$STATE/.lock"
flock -w 300 9 || die "could not lock $STATE/.lock"

case "${1:-}" in
start) cmd_start ;;
stop) cmd_stop ;;
status) cmd_status ;;
env) echo "export SLURM_CONF=$CONF" ;;
*)
    echo "usage: $0 start|stop|status|env" >&2
    exit 2
    ;;
esac
