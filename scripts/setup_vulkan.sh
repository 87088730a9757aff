#!/usr/bin/env bash
# Make sure SAPIEN finds a Vulkan device it accepts.
#
#   scripts/setup_vulkan.sh [--stamp KEY] [--force]
#
# 1. Probe the machine's own Vulkan (a GPU driver): a subprocess builds a SAPIEN scene with a red box,
#    takes a camera picture and checks that the box is there and red. If that works, do nothing more
#    (and remove any software driver left in .vulkan/, so scripts/env.sh sets no VK_ICD_FILENAMES).
# 2. Otherwise use Mesa 25 lavapipe from bookworm-backports, unpacked into .vulkan/root with `apt-get
#    download` + `dpkg -x`, with a private apt configuration under .vulkan/apt: the system's apt sources
#    and its Mesa are not changed and root is not needed. Debian 12's own Mesa 22.3 lavapipe is not
#    enough (SAPIEN: "Failed to find a supported physical device cpu").
# 3. Probe again through scripts/env.sh; fail loudly if the picture is still wrong.
# --stamp KEY writes KEY into .vulkan/stamp on success (scripts/setup.sh uses it to skip this next time).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${VENV:-.venv}"
case "$VENV" in /*) ;; *) VENV="$ROOT/$VENV" ;; esac
PY="$VENV/bin/python"
VK="$ROOT/.vulkan"
MESA_VERSION="${AFFORDGEN_MESA_VERSION:-25.0.7-2~bpo12+1}"  # the version seen working; see docs/install.md
DEBIAN_MIRROR="${AFFORDGEN_DEBIAN_MIRROR:-http://deb.debian.org/debian}"
PROBE_TIMEOUT="${AFFORDGEN_VULKAN_PROBE_TIMEOUT:-240}"
STAMP_KEY=""
FORCE=0
while [ $# -gt 0 ]; do
    case "$1" in
        --stamp) STAMP_KEY="$2"; shift 2 ;;
        --force) FORCE=1; shift ;;
        *) echo "setup_vulkan.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done

log() { echo "[setup_vulkan] $*" >&2; }
die() { echo "[setup_vulkan] ERROR: $*" >&2; exit 1; }

[ -x "$PY" ] || die "$PY is missing: run scripts/setup.sh (it installs the venv first)"

# The probe: a red box in front of a camera; pass only if the picture shows it (a device that
# "works" but renders nothing is no use to the point-cloud policy).
PROBE_PY='
import sys
import sapien
scene = sapien.Scene()
scene.set_ambient_light([0.6, 0.6, 0.6])
builder = scene.create_actor_builder()
builder.add_box_visual(half_size=[0.1, 0.1, 0.1], material=[1.0, 0.0, 0.0])
builder.build_kinematic(name="box")
camera = scene.add_camera("probe", 64, 64, 1.0, 0.01, 10.0)
camera.set_local_pose(sapien.Pose([-1.0, 0.0, 0.0]))
scene.update_render()
camera.take_picture()
color = camera.get_picture("Color")
position = camera.get_picture("Position")
hit = position[..., 2] < 0
n = int(hit.sum())
red = float(color[..., 0][hit].mean()) if n else 0.0
green = float(color[..., 1][hit].mean()) if n else 0.0
device = scene.render_system.device
print(f"PROBE device={device.name!r} cpu={device.is_cpu()} box_pixels={n} red={red:.2f} green={green:.2f}")
sys.exit(0 if (n > 50 and red > green + 0.3) else 3)
'

# run_probe LABEL: runs the probe in the current environment; prints its summary line; returns its status.
run_probe() {
    local out rc=0
    out="$(cd "$ROOT" && timeout "$PROBE_TIMEOUT" "$PY" -c "$PROBE_PY" 2>&1)" || rc=$?
    if [ $rc -eq 0 ]; then
        log "$1: OK $(grep '^PROBE' <<<"$out" | tail -n1)"
    elif [ $rc -eq 124 ]; then
        log "$1: no picture within ${PROBE_TIMEOUT}s"
    else
        log "$1: failed (exit $rc): $(grep -E '^PROBE|Error|error' <<<"$out" | tail -n1)"
    fi
    return $rc
}

# The machine's own Vulkan: the environment without what scripts/env.sh adds for .vulkan/.
probe_native() (
    export AFFORDGEN_RUNTIME_ENV=0  # the venv's start-up hook would point SAPIEN at .vulkan/ otherwise
    if [[ "${VK_ICD_FILENAMES:-}" == "$VK"/* ]]; then unset VK_ICD_FILENAMES; fi
    local p out=""
    IFS=: read -ra parts <<<"${LD_LIBRARY_PATH:-}"
    for p in "${parts[@]}"; do [[ -n "$p" && "$p" != "$VK"/* ]] && out="${out:+$out:}$p"; done
    if [ -n "$out" ]; then export LD_LIBRARY_PATH="$out"; else unset LD_LIBRARY_PATH; fi
    run_probe "machine's own Vulkan"
)

probe_lavapipe() (
    # shellcheck source=scripts/env.sh
    . "$ROOT/scripts/env.sh"
    [ -n "${VK_ICD_FILENAMES:-}" ] || { log "no lavapipe in .vulkan/root"; return 1; }
    run_probe "lavapipe from .vulkan/"
)

write_stamp() {
    mkdir -p "$VK"
    echo '*' >"$VK/.gitignore"  # nothing in here belongs in git
    if [ -n "$STAMP_KEY" ]; then printf '%s %s\n' "$STAMP_KEY" "$1" >"$VK/stamp.tmp" && mv "$VK/stamp.tmp" "$VK/stamp"; fi
}

install_lavapipe() {
    command -v apt-get >/dev/null && command -v dpkg >/dev/null \
        || die "no apt-get/dpkg here (not Debian?). Install Mesa >= 24 'mesa-vulkan-drivers' (lavapipe) and libvulkan1 by hand."
    local apt="$VK/apt" keyring=""
    mkdir -p "$apt/lists/partial" "$apt/cache/archives/partial" "$apt/sources.list.d" "$apt/preferences.d" "$VK/debs"
    echo '*' >"$VK/.gitignore"
    [ -f /usr/share/keyrings/debian-archive-keyring.gpg ] && keyring=" [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg]"
    cat >"$apt/sources.list" <<EOF
deb$keyring $DEBIAN_MIRROR bookworm main
deb$keyring $DEBIAN_MIRROR bookworm-backports main
EOF
    local opts=(-o "Dir::Etc::SourceList=$apt/sources.list" -o "Dir::Etc::SourceParts=$apt/sources.list.d"
                -o "Dir::Etc::Preferences=$apt/preferences" -o "Dir::Etc::PreferencesParts=$apt/preferences.d"
                -o "Dir::State::Lists=$apt/lists" -o "Dir::Cache=$apt/cache" -o "Debug::NoLocking=1" -q)
    [ "$(id -u)" -eq 0 ] && opts+=(-o "APT::Sandbox::User=root")  # _apt may not read the project folder
    log "fetching the bookworm + bookworm-backports package lists into .vulkan/apt (system apt untouched)"
    apt-get "${opts[@]}" update >"$apt/update.log" 2>&1 || { cat "$apt/update.log" >&2; die "apt-get update failed"; }

    # Resolve against the system's installed packages. Take from backports only what this Mesa needs newer
    # than bookworm has (libdrm): `-t bookworm-backports` would also drag in Mesa 25's GL libraries, which
    # would then shadow the system's GL through LD_LIBRARY_PATH.
    local want=("mesa-vulkan-drivers=$MESA_VERSION" libvulkan1) sim="" tries extra
    if ! apt-cache "${opts[@]}" show "mesa-vulkan-drivers=$MESA_VERSION" >/dev/null 2>&1; then
        log "mesa-vulkan-drivers $MESA_VERSION is not in bookworm-backports any more; taking its current one"
        want=("mesa-vulkan-drivers/bookworm-backports" libvulkan1)
    fi
    for tries in 1 2 3 4; do
        if sim="$(apt-get "${opts[@]}" -s install --no-install-recommends "${want[@]}" 2>&1)"; then break; fi
        # "Depends: libdrm2 (>= 2.4.121) but 2.4.114-1+b1 is to be installed" -> ask for backports' libdrm2
        mapfile -t extra < <(sed -nE 's/.*Depends: ([^ ]+) \(.*\) but .* is to be installed.*/\1\/bookworm-backports/p' <<<"$sim" | sort -u)
        [ ${#extra[@]} -gt 0 ] && [ "$tries" -lt 4 ] || { echo "$sim" >&2; die "cannot resolve ${want[*]}"; }
        want+=("${extra[@]}")
    done
    # What the system lacks (or has too old) for this Mesa: "Inst NAME [OLD] (VERSION ...)".
    local pkgs
    mapfile -t pkgs < <(sed -nE 's/^Inst ([^ ]+) (\[[^]]*\] )?\(([^ ]+) .*/\1=\3/p' <<<"$sim")
    [ ${#pkgs[@]} -gt 0 ] || { echo "$sim" >&2; die "apt resolved nothing to download"; }
    log "downloading ${#pkgs[@]} packages: ${pkgs[*]}"
    rm -f "$VK/debs/"*.deb
    (cd "$VK/debs" && apt-get "${opts[@]}" download "${pkgs[@]}" >"$apt/download.log" 2>&1) \
        || { cat "$apt/download.log" >&2; die "apt-get download failed"; }
    rm -rf "$VK/root.new"
    mkdir -p "$VK/root.new"
    local deb
    for deb in "$VK/debs/"*.deb; do dpkg -x "$deb" "$VK/root.new"; done
    [ -f "$VK/root.new/usr/share/vulkan/icd.d/lvp_icd.json" ] || die "no lvp_icd.json in the unpacked packages"
    rm -rf "$VK/root"
    mv "$VK/root.new" "$VK/root"
    printf '%s\n' "${pkgs[@]}" >"$VK/packages.txt"
    rm -rf "$apt/lists" "$apt/cache" "$VK/debs"  # 30 MB of package lists and .debs, not needed any more
    log "unpacked into .vulkan/root: $(grep '^mesa-vulkan-drivers=' "$VK/packages.txt")"
}

if [ "$FORCE" -eq 1 ]; then rm -rf "$VK/root" "$VK/stamp"; fi

if probe_native; then
    if [ -d "$VK/root" ]; then log "a device of the machine's own works: removing the software one in .vulkan/root"; fi
    rm -rf "$VK/root" "$VK/debs" "$VK/apt" "$VK/packages.txt"
    write_stamp native
    log "using the machine's own Vulkan device; scripts/env.sh sets no VK_ICD_FILENAMES"
    exit 0
fi

if [ -f "$VK/root/usr/share/vulkan/icd.d/lvp_icd.json" ] && probe_lavapipe; then
    write_stamp lavapipe
    exit 0
fi

log "no usable Vulkan device: installing Mesa lavapipe (software Vulkan) into .vulkan/"
install_lavapipe
probe_lavapipe || die "lavapipe from .vulkan/ does not render either; see docs/install.md (Vulkan) for doing it by hand"
write_stamp lavapipe
log "done: 'source scripts/env.sh' sets VK_ICD_FILENAMES and LD_LIBRARY_PATH for it"
