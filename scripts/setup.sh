#!/usr/bin/env bash
# Set up everything AffordGen needs, or do nothing (in about a second) when it is all there already.
#
#   scripts/setup.sh            (what `make setup`, `make test` and `make demo` run first)
#   VENV=path scripts/setup.sh  (another venv location; default .venv at the repo root)
#   scripts/setup.sh --force    (re-check and re-install even when the stamps match)
#
# Steps (see docs/install.md, "Install and dependencies"):
#   1. System packages (libusb-1.0-0 for open3d; python3.11 + venv and a compiler where they are missing):
#      installed with apt-get as root (or sudo -n); otherwise print the exact command and exit 1.
#   2. .venv: exactly the lock -- `pip install --require-hashes --no-deps -r requirements/lock.txt` (every
#      transitive package pinned with its hashes by scripts/lock.sh; torch is the CPU build from pip's
#      find-links), then requirements/no-deps.txt the same way, then the project editable
#      (`pip install -e . --no-deps`). A venv that already holds every pin is only verified.
#   3. Guard: numpy must be < 2 (mplib 0.1.1 segfaults with numpy 2 and `pip check` does not notice).
#   4. Vulkan for SAPIEN: scripts/setup_vulkan.sh (a GPU's own driver, else Mesa lavapipe into .vulkan/).
#   5. .dagster_home/dagster.yaml (SQLite storage, telemetry off) if missing.
# The stamp $VENV/.affordgen-setup holds the hash of requirements/*.txt + pyproject.toml; .vulkan/stamp
# a hash of the host name, SAPIEN's version and setup_vulkan.sh. When both match (and a 0.5 s check finds every pin still installed), nothing is installed
# or probed again.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="${VENV:-.venv}"
case "$VENV" in /*) ;; *) VENV="$ROOT/$VENV" ;; esac
export VENV
PY="$VENV/bin/python"
LOCK="$ROOT/requirements/lock.txt"
NODEPS_LOCK="$ROOT/requirements/no-deps.txt"
STAMP="$VENV/.affordgen-setup"
VK_STAMP="$ROOT/.vulkan/stamp"
FORCE=0
[ "${1:-}" = "--force" ] && FORCE=1
export PIP_DISABLE_PIP_VERSION_CHECK=1 DEBIAN_FRONTEND=noninteractive

T0=$(date +%s)
log() { echo "[setup +$(($(date +%s) - T0))s] $*" >&2; }
die() { echo "[setup] ERROR: $*" >&2; exit 1; }

[ -f "$LOCK" ] && [ -f "$NODEPS_LOCK" ] || die "requirements/lock.txt or requirements/no-deps.txt is missing (make lock)"
KEY="$(sha256sum requirements/lock.txt requirements/no-deps.txt pyproject.toml | sha256sum | cut -c1-16)"
# The Vulkan probe depends on the machine, SAPIEN's version and setup_vulkan.sh, not on the rest of the lock.
vulkan_key() {
    local sapien
    sapien="$(cd "$VENV"/lib/python3.11/site-packages 2>/dev/null && ls -d sapien-*.dist-info 2>/dev/null | head -n1)"
    { cat scripts/setup_vulkan.sh; echo "${sapien:-no-sapien} $(uname -n)"; } | sha256sum | cut -c1-16
}

ensure_dagster_home() {
    local home="$ROOT/.dagster_home"
    [ -f "$home/dagster.yaml" ] && return 0
    mkdir -p "$home"
    cat >"$home/dagster.yaml.tmp" <<'EOF'
# Local Dagster instance for `make demo` and `make dev` (DAGSTER_HOME=.dagster_home).
# No storage section: Dagster's default, SQLite files in this folder, is what we want.
telemetry:
  enabled: false
EOF
    mv "$home/dagster.yaml.tmp" "$home/dagster.yaml"
    log "wrote .dagster_home/dagster.yaml"
}

have_libusb() { grep -q 'libusb-1\.0\.so\.0' <<<"$(/sbin/ldconfig -p 2>/dev/null || ldconfig -p 2>/dev/null)"; }

# verify_venv: 0 = every pin in lock.txt is installed and the project is installed editable from here;
# 10 = something is missing or differs (listed); 20 = numpy >= 2 (fatal: mplib would segfault).
VERIFY_PY='
import json, sys
from importlib import metadata
from pathlib import Path
from urllib.parse import unquote, urlparse

locks, root = [Path(p) for p in sys.argv[1].split(":")], Path(sys.argv[2]).resolve()
try:
    from packaging.requirements import Requirement
except ImportError:  # a bare venv: pip always carries packaging
    from pip._vendor.packaging.requirements import Requirement
problems = []
def entries(path):  # "name==1.0 ; marker \\ --hash=... \\ --hash=..." with "# via" comment lines
    text = path.read_text().replace("\\\n", " ")
    for raw in text.splitlines():
        line = raw.split(" --hash", 1)[0].split("#", 1)[0].strip()
        if line and not line.startswith("-"):
            yield line
for line in (e for lock in locks for e in entries(lock)):
    req = Requirement(line)
    if req.marker is not None and not req.marker.evaluate():
        continue
    try:
        version = metadata.version(req.name)
    except metadata.PackageNotFoundError:
        problems.append(f"{req.name}: not installed")
        continue
    if req.specifier and not req.specifier.contains(version, prereleases=True):
        problems.append(f"{req.name}: {version} installed, the lock says {req.specifier}")
editable_here = False
for dist in metadata.distributions(name="affordgen"):  # the source tree may hold a stale affordgen.egg-info too
    url = json.loads(dist.read_text("direct_url.json") or "{}")
    where = Path(unquote(urlparse(url.get("url", "")).path)).resolve()
    editable_here = editable_here or (bool(url.get("dir_info", {}).get("editable")) and where == root)
if not editable_here:
    problems.append(f"affordgen: not installed editable from {root}")
if not (Path(sys.executable).parent / "affordgen").exists():
    problems.append("affordgen console script missing")
try:
    numpy_version = metadata.version("numpy")
except metadata.PackageNotFoundError:
    numpy_version = None
if numpy_version is not None and int(numpy_version.split(".")[0]) >= 2:
    print(f"numpy {numpy_version} is installed: mplib 0.1.1 segfaults with numpy 2 (pip check does not see it).")
    print("Fix: .venv/bin/pip install numpy==1.26.4, then find what pulled numpy 2 in (pip install --dry-run).")
    sys.exit(20)
for p in problems:
    print(p)
sys.exit(10 if problems else 0)
'
# pip install, quietly; without the hundreds of "file:///opt/... is ignored" warnings some pip.conf cause.
pip_install() {
    local rc=0
    "$PY" -m pip install --progress-bar off -q "$@" 2> >(grep -v 'is ignored: it is neither a file nor a directory' >&2) || rc=$?
    return $rc
}
# quietly CMD...: no output unless CMD fails (setuptools' editable-install banner is noise).
quietly() {
    local out rc=0
    out="$("$@" 2>&1)" || rc=$?
    [ $rc -eq 0 ] || { echo "$out" >&2; return $rc; }
}
verify_venv() { "$PY" -P -c "$VERIFY_PY" "$LOCK:$NODEPS_LOCK" "$ROOT"; }  # -P: not the cwd on sys.path

# Names of the packages the lock pins (lower case, "-" for "_" and ".").
locked_names() {
    sed -nE 's/^([A-Za-z0-9][A-Za-z0-9._-]*)==.*/\1/p' "$LOCK" | tr 'A-Z_.' 'a-z--'
}

# The venv's start-up hook (affordgen_ops/runtime_env.py): every process of the venv -- .venv/bin/python,
# affordgen, dagster, dg, pytest -- finds the software Vulkan device and DAGSTER_HOME without sourcing
# scripts/env.sh. Cheap and idempotent, so it runs on the fast path too.
install_startup_hook() {
    local site pth want
    site="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" || return 1
    pth="$site/affordgen_env.pth"
    want='import affordgen_ops.runtime_env; affordgen_ops.runtime_env.configure()'
    if [ -f "$ROOT/.vulkan/root/usr/share/vulkan/icd.d/lvp_icd.json" ]; then
        "$PY" -P -c 'import sys; sys.path.insert(0, sys.argv[1]); from affordgen_ops.runtime_env import write_absolute_icd; write_absolute_icd()' "$ROOT" \
            || die "could not write .vulkan/lvp_icd.json"
    else
        rm -f "$ROOT/.vulkan/lvp_icd.json"
    fi
    [ "$(cat "$pth" 2>/dev/null)" = "$want" ] && return 0
    echo "$want" >"$pth.tmp" && mv "$pth.tmp" "$pth"
    log "wrote $(basename "$pth") into the venv (Vulkan and DAGSTER_HOME without scripts/env.sh)"
}

ensure_dagster_home

# --- fast path: everything recorded as done for this lock.txt + pyproject.toml, and the venv still holds
# every pin (0.5 s: catches a hand-installed numpy 2 or a pin changed by some other pip install).
if [ $FORCE -eq 0 ] && [ -x "$PY" ] && [ "$(cat "$STAMP" 2>/dev/null)" = "$KEY" ] \
        && [ "$(cut -d' ' -f1 "$VK_STAMP" 2>/dev/null)" = "$(vulkan_key)" ] && have_libusb; then
    rc=0; out="$(verify_venv)" || rc=$?
    [ $rc -eq 20 ] && die "$out"
    if [ $rc -eq 0 ]; then
        install_startup_hook
        log "up to date (stamp $KEY; $(cut -d' ' -f2 "$VK_STAMP") Vulkan)"
        exit 0
    fi
    log "stamp matches but the venv drifted: $(echo "$out" | head -n 8 | paste -sd';' -)"
fi

# One setup at a time (make test and make demo started together must not both pip install).
LOCKFILE="${TMPDIR:-/tmp}/affordgen-setup-$(id -u)-$(echo "$ROOT" | sha256sum | cut -c1-12).lock"
if command -v flock >/dev/null && { exec 9>"$LOCKFILE"; } 2>/dev/null; then
    flock 9
fi

# --- 1. system packages -------------------------------------------------------------------------------
pick_python() {
    local c
    for c in "${AFFORDGEN_PYTHON:-}" python3.11 /usr/bin/python3.11; do
        [ -n "$c" ] && command -v "$c" >/dev/null 2>&1 || continue
        if "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
            command -v "$c"; return 0
        fi
    done
    return 1
}

SYS_PKGS=()
have_libusb || SYS_PKGS+=(libusb-1.0-0)
BASE_PY=""
if [ ! -x "$PY" ]; then
    if BASE_PY="$(pick_python)"; then
        "$BASE_PY" -c 'import ensurepip, venv' 2>/dev/null || SYS_PKGS+=(python3.11-venv)
        "$BASE_PY" -c 'import os, sys, sysconfig; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' \
            || SYS_PKGS+=(python3.11-dev)
    else
        SYS_PKGS+=(python3.11 python3.11-venv python3.11-dev)
    fi
    # fpsample has no wheel: pip compiles it (C++).
    command -v g++ >/dev/null && command -v gcc >/dev/null || SYS_PKGS+=(build-essential)
fi
if [ ${#SYS_PKGS[@]} -gt 0 ]; then
    INSTALL_CMD="apt-get update && apt-get install -y --no-install-recommends ${SYS_PKGS[*]}"
    if [ "$(id -u)" -eq 0 ]; then SUDO=""
    elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then SUDO="sudo -n"
    else
        echo "[setup] ERROR: missing system packages: ${SYS_PKGS[*]}" >&2
        echo "[setup] This user cannot install them (not root, no password-less sudo). Run as root:" >&2
        echo "    $INSTALL_CMD" >&2
        echo "[setup] then run 'make setup' again." >&2
        exit 1
    fi
    log "installing system packages: ${SYS_PKGS[*]}"
    $SUDO apt-get update -q >/dev/null
    $SUDO apt-get install -y -q --no-install-recommends "${SYS_PKGS[@]}" >/dev/null
    have_libusb || die "libusb-1.0-0 is still missing after apt-get install"
fi

# --- 2. the venv ------------------------------------------------------------------------------------------
if [ ! -x "$PY" ]; then
    [ -n "$BASE_PY" ] || BASE_PY="$(pick_python)" || die "no python3.11 found (set AFFORDGEN_PYTHON=/path/to/python3.11)"
    log "creating $VENV with $BASE_PY"
    "$BASE_PY" -m venv "$VENV"
fi
"$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' \
    || die "$VENV is not Python 3.11 ($("$PY" -V 2>&1)); move it away and run setup again"

rc=0
out="$(verify_venv)" || rc=$?
[ $rc -eq 20 ] && die "$out"
if [ $rc -eq 0 ] && [ $FORCE -eq 0 ]; then
    log "venv already holds every pin in requirements/lock.txt: not reinstalling"
    if [ "$(cat "$STAMP" 2>/dev/null)" != "$KEY" ]; then
        log "pip install -e . --no-deps (pyproject.toml may have changed: entry points, metadata)"
        quietly pip_install -e . --no-deps
    fi
else
    [ -n "$out" ] && log "venv needs: $(echo "$out" | head -n 8 | paste -sd';' -)"
    log "pip install --require-hashes --no-deps -r requirements/lock.txt ($(locked_names | wc -l) packages), then no-deps.txt"
    pip_install --require-hashes --no-deps -r "$LOCK"
    pip_install --require-hashes --no-deps -r "$NODEPS_LOCK"
    log "pip install -e . --no-deps"
    quietly pip_install -e . --no-deps
    rc=0; out="$(verify_venv)" || rc=$?
    [ $rc -eq 0 ] || die "after installing, the venv still does not match requirements/lock.txt:
$out"
fi

# --- 3. guard: pip check on what lock.txt asks for ---------------------------------------------------------
# numpy < 2 was checked above. pip check's complaints about packages lock.txt asks for are fatal; those
# about "# no-deps" packages (missing deps on purpose) or packages installed by hand only warn.
if ! pc="$("$PY" -m pip check 2>&1)"; then
    declare -A PINNED=()
    while IFS= read -r name; do PINNED[$name]=1; done < <(locked_names)
    fatal=""
    while IFS= read -r l; do
        name="$(tr 'A-Z_.' 'a-z--' <<<"${l%% *}")"
        if [ -n "${PINNED[$name]:-}" ]; then fatal+="$l"$'\n'; else log "pip check (warning only): $l"; fi
    done <<<"$pc"
    [ -z "$fatal" ] || die "pip check found broken requirements of pinned packages:
$fatal"
fi

# Packages in the venv that no lock names (installed by hand): a fresh setup would not have them.
extra="$("$PY" -P - "$LOCK" "$NODEPS_LOCK" <<'PYEOF'
import re, sys
from importlib import metadata
norm = lambda n: re.sub(r"[-_.]+", "-", n).lower()
locked = {norm(m) for p in sys.argv[1:] for m in re.findall(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==", open(p).read(), re.M)}
extra = sorted({f"{d.metadata['Name']} {d.version}" for d in metadata.distributions()
                if norm(d.metadata["Name"]) not in locked | {"affordgen", "pip"}})
print(", ".join(extra))
PYEOF
)"
[ -z "$extra" ] || log "warning: installed but in no lock (add them to pyproject.toml and run make lock): $extra"

echo "$KEY" >"$STAMP.tmp" && mv "$STAMP.tmp" "$STAMP"

# --- 4. Vulkan ---------------------------------------------------------------------------------------------
VK_KEY="$(vulkan_key)"
if [ $FORCE -eq 1 ] || [ "$(cut -d' ' -f1 "$VK_STAMP" 2>/dev/null)" != "$VK_KEY" ]; then
    log "checking for a Vulkan device SAPIEN accepts"
    "$ROOT/scripts/setup_vulkan.sh" --stamp "$VK_KEY"
fi

install_startup_hook
log "done (stamp $KEY; $(cut -d' ' -f2 "$VK_STAMP") Vulkan). Every .venv/bin/ command finds it by itself."
