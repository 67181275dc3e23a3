# Shared set-up of the thesis-reproduction scripts (sourced, not run).
#
# - finds `mapqual` (on PATH, else the repository's .venv) and a Python to write RESULTS.md;
# - `step OUTPUT mapqual CMD ...` runs one command unless OUTPUT already exists (so an
#   interrupted script resumes where it stopped), echoes the exact command line and appends
#   "date <TAB> seconds <TAB> 1-min load average <TAB> command" to $LOG (out/commands.tsv);
# - FRESH=1 removes the experiment's out/ folder first.
set -euo pipefail

REPRO_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO_DIR=$(cd "$REPRO_DIR/../.." && pwd)
if ! command -v mapqual >/dev/null 2>&1 && [ -x "$REPO_DIR/.venv/bin/mapqual" ]; then
    PATH="$REPO_DIR/.venv/bin:$PATH"
fi
if ! command -v mapqual >/dev/null 2>&1; then
    echo "mapqual not found: install it (pip install -e $REPO_DIR) or activate its virtual environment" >&2
    exit 1
fi
if [ -z "${PYTHON:-}" ]; then
    _bin=$(dirname "$(command -v mapqual)")
    if [ -x "$_bin/python" ]; then PYTHON="$_bin/python"; else PYTHON=python3; fi
fi
export MPLBACKEND=Agg

# start_experiment DIR: cd into DIR, prepare out/ and the command log
start_experiment() {
    cd "$1"
    if [ "${FRESH:-0}" = "1" ]; then rm -rf out; fi
    mkdir -p out
    LOG="$PWD/out/commands.tsv"
    T_START=$(date +%s%N)
    LOAD_START=$(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null || echo unknown)
}

# shell_line ARGS...: the arguments as a command line to copy (quoted only where needed)
shell_line() {
    local a out=""
    for a in "$@"; do
        if [[ -z $a ]]; then
            out+="'' "
        elif [[ $a =~ ^[A-Za-z0-9_./,:=@%+-]+$ ]]; then
            out+="$a "
        else
            out+="'${a//\'/\'\\\'\'}' "
        fi
    done
    printf '%s' "${out% }"
}

# step OUTPUT COMMAND...: run COMMAND unless OUTPUT exists; log its wall time
step() {
    local out=$1
    shift
    local line
    line=$(shell_line "$@")
    if [ -e "$out" ]; then
        echo "  [already done] $line"
        return 0
    fi
    echo "+ $line"
    local t0 t1
    t0=$(date +%s%N)
    "$@"
    t1=$(date +%s%N)
    printf '%s\t%d.%03d\t%s\t%s\n' "$(date -u +%Y-%m-%dT%H:%M:%SZ)" $(((t1 - t0) / 1000000000)) $((((t1 - t0) / 1000000) % 1000)) \
        "$(cut -d' ' -f1 /proc/loadavg 2>/dev/null || echo nan)" "$line" >>"$LOG"
}

# finish_experiment: write out/timing.json (wall time of this invocation)
finish_experiment() {
    local t1
    t1=$(date +%s%N)
    printf '{"invocation_seconds": %d.%03d, "finished": "%s", "load_start": "%s", "load_average": "%s", "cores": %s}\n' \
        $(((t1 - T_START) / 1000000000)) $((((t1 - T_START) / 1000000) % 1000)) "$(date -u +%Y-%m-%dT%H:%M:%SZ)" "$LOAD_START" \
        "$(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null || echo unknown)" "$(nproc 2>/dev/null || echo 0)" >out/timing.json
}
