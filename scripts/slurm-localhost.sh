#!/usr/bin/env bash
# A one-node Slurm cluster on this machine (munged, slurmctld, slurmd; no systemd, no
# cgroups), for the sweep's Slurm test and for trying `paramix sweep slurm` by hand.
#
#   scripts/slurm-localhost.sh start    # prints `export SLURM_CONF=... PARAMIX_SLURM=1`
#   eval "$(scripts/slurm-localhost.sh start)" && cargo test --release --test main -- sweep
#   scripts/slurm-localhost.sh stop
#
# Needs root and Debian's `slurm-wlm munge` (apt-get install -y slurm-wlm munge). State,
# logs and the rendered slurm.conf live in $PARAMIX_SLURM_DIR (default /tmp/paramix-slurm).
# Log lines go to stderr; only the exports go to stdout.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
state="${PARAMIX_SLURM_DIR:-/tmp/paramix-slurm}"
conf="$state/slurm.conf"
host="$(hostname -s)"
log() { echo "slurm-localhost: $*" >&2; }
die() { log "$*"; exit 1; }

# Whether process $1 is running (not gone, not a zombie awaiting its reaper).
running() {
    local stat
    stat="$(cat "/proc/$1/stat" 2>/dev/null)" || return 1
    [[ "$(echo "${stat##*) }" | cut -d' ' -f1)" != Z ]]
}

start_munge() {
    [[ -f /etc/munge/munge.key ]] || mungekey --create --force
    chown munge:munge /etc/munge/munge.key
    chmod 0400 /etc/munge/munge.key
    mkdir -p /run/munge
    chown munge:munge /run/munge
    chmod 0755 /run/munge
    if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
        return
    fi
    runuser -u munge -- /usr/sbin/munged
    touch "$state/munged.ours"
    for _ in $(seq 50); do
        munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && return
        sleep 0.1
    done
    die "munged did not start"
}

start() {
    [[ $EUID -eq 0 ]] || die "run as root (the daemons run as root here)"
    for b in sbatch squeue scontrol sinfo slurmctld slurmd munged mungekey; do
        command -v "$b" >/dev/null || die "$b not found: apt-get install -y slurm-wlm munge"
    done
    local t0=$SECONDS
    mkdir -p "$state/ctld" "$state/d"
    getent hosts "$host" >/dev/null || echo "127.0.0.1 $host" >>/etc/hosts
    start_munge
    local mem
    mem=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 512 ))
    sed -e "s|@HOST@|$host|g" -e "s|@STATE@|$state|g" -e "s|@CPUS@|$(nproc)|g" \
        -e "s|@MEM@|$mem|g" -e "s|@CTLD_PORT@|${PARAMIX_SLURMCTLD_PORT:-6817}|g" \
        -e "s|@D_PORT@|${PARAMIX_SLURMD_PORT:-6818}|g" \
        "$here/slurm.conf.in" >"$conf"
    export SLURM_CONF="$conf"
    if ! scontrol ping 2>/dev/null | grep -q UP; then
        slurmctld -f "$conf"
    fi
    if ! [[ -f "$state/slurmd.pid" ]] || ! running "$(cat "$state/slurmd.pid")"; then
        slurmd -f "$conf"
    fi
    for _ in $(seq 150); do
        if sinfo -h -o %T 2>/dev/null | grep -Eqx '(idle|mixed|allocated)'; then
            log "cluster up on $host in $((SECONDS - t0)) s ($(nproc) CPUs; logs in $state)"
            echo "export SLURM_CONF=$conf PARAMIX_SLURM=1"
            return
        fi
        sleep 0.2
    done
    die "the node did not come up; see $state/slurmctld.log and $state/slurmd.log"
}

stop() {
    export SLURM_CONF="$conf"
    [[ -f "$conf" ]] && scontrol shutdown >/dev/null 2>&1 || true
    for f in slurmctld slurmd; do
        local pidf="$state/$f.pid"
        [[ -f "$pidf" ]] || continue
        local pid
        pid="$(cat "$pidf")"
        for _ in $(seq 100); do running "$pid" || break; sleep 0.1; done
        if running "$pid"; then kill "$pid" 2>/dev/null || true; fi
    done
    if [[ -f "$state/munged.ours" && -f /run/munge/munged.pid ]]; then
        kill "$(cat /run/munge/munged.pid)" 2>/dev/null || true
        rm -f "$state/munged.ours"
    fi
    log "stopped"
}

status() {
    export SLURM_CONF="$conf"
    sinfo && squeue
}

case "${1:-}" in
    start) start ;;
    stop) stop ;;
    status) status ;;
    *) echo "usage: $0 start|stop|status" >&2; exit 2 ;;
esac
