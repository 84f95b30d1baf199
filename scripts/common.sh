# shellcheck shell=bash
# Sourced by the project's scripts (not executed): repo root, network rule, venv bootstrap.
#   . "$(dirname -- "${BASH_SOURCE[0]}")/common.sh"
# Works from any working directory and under `set -euo pipefail`.

REPO="$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd -P)"
export REPO

# Network rule: DDS discovery stays on this host, in a domain of our own. User values win.
unset ROS_LOCALHOST_ONLY
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
    ROS_DOMAIN_ID=$(( ($$ % 100) + 1 ))
fi
export ROS_DOMAIN_ID

export MPLBACKEND=Agg

# Print a CPython 3.11 or 3.12 interpreter that can create a venv; return 1 if there is none.
_find_python() {
    local cand exe
    local -a cands=(python3 python3.12 python3.11)
    if command -v pyenv >/dev/null 2>&1; then
        local root
        root="$(pyenv root 2>/dev/null || true)"
        if [ -n "$root" ]; then
            for cand in "$root"/versions/3.12*/bin/python3 "$root"/versions/3.11*/bin/python3; do
                if [ -x "$cand" ]; then cands+=("$cand"); fi
            done
        fi
    fi
    for cand in "${cands[@]}"; do
        if exe="$("$cand" -c 'import sys, venv, ensurepip
ok = sys.implementation.name == "cpython" and sys.version_info[:2] in ((3, 11), (3, 12))
print(sys.executable) if ok else sys.exit(1)' 2>/dev/null)" && [ -n "$exe" ]; then
            echo "$exe"
            return 0
        fi
    done
    return 1
}

# Fingerprint of the files that decide what the venv holds.
_install_stamp() {
    cat "$REPO/setup.py" "$REPO/package.xml" "$REPO/setup.cfg" "$REPO/constraints.txt" \
        | sha256sum | cut -d' ' -f1
}

# Create $REPO/.venv if missing, (re)install the package with its test extras, every
# dependency at the version constraints.txt pins (scripts/refresh_constraints rewrites it),
# when setup.py, setup.cfg, package.xml or constraints.txt changed since the last install, and
# put .venv/bin first on PATH.
# pip runs with -qq: errors only (-q would still print one warning per missing local index entry).
bootstrap_venv() {
    local venv="$REPO/.venv"
    local stamp_file="$venv/.microrobot-install-stamp"
    local py want
    if [ ! -x "$venv/bin/python" ]; then
        if ! py="$(_find_python)"; then
            echo "error: no CPython 3.11 or 3.12 with venv found (tried python3, python3.12, python3.11, pyenv versions)" >&2
            return 1
        fi
        rm -rf "$venv"
        "$py" -m venv "$venv"
    fi
    want="$(_install_stamp)"
    if [ "$(cat "$stamp_file" 2>/dev/null || true)" != "$want" ]; then
        echo "bootstrapping .venv (first run only)..."
        "$venv/bin/python" -m pip install -qq --disable-pip-version-check \
            -c "$REPO/constraints.txt" -e "$REPO[test]"
        echo "$want" >"$stamp_file"
    fi
    export VIRTUAL_ENV="$venv"
    export PATH="$venv/bin:$PATH"
    hash -r
}
