# shellcheck shell=sh
# Environment for running AffordGen code: source it (`. scripts/env.sh`) before python/pytest/dagster.
#
# Why: SAPIEN (and so every ManiSkill task) needs a Vulkan device. On a machine without a GPU,
# scripts/setup_vulkan.sh unpacks Mesa 25 lavapipe (bookworm-backports) into .vulkan/root without touching
# the system's Mesa; this file points the Vulkan loader at it. When setup found a usable device of the
# machine's own (a GPU), .vulkan/root does not exist and nothing is set here.
# POSIX sh on purpose: Make recipes (/bin/sh) and bash both source it. Safe to source twice.

if [ -n "${BASH_SOURCE:-}" ]; then
    AFFORDGEN_ROOT="$(cd "$(dirname "${BASH_SOURCE}")/.." && pwd)"
elif [ -z "${AFFORDGEN_ROOT:-}" ]; then
    AFFORDGEN_ROOT="$(pwd)"  # dash/zsh cannot tell a sourced file's path: assume the repo root
fi
export AFFORDGEN_ROOT

_affordgen_vk="$AFFORDGEN_ROOT/.vulkan/root"
if [ -f "$_affordgen_vk/usr/share/vulkan/icd.d/lvp_icd.json" ]; then
    # lvp_icd.json names libvulkan_lvp.so without a path: the loader finds it (and the newer libdrm and
    # libvulkan1 it came with) through LD_LIBRARY_PATH. SAPIEN also takes libvulkan.so.1 from there.
    export VK_ICD_FILENAMES="$_affordgen_vk/usr/share/vulkan/icd.d/lvp_icd.json"
    case ":${LD_LIBRARY_PATH:-}:" in
        *":$_affordgen_vk/usr/lib/x86_64-linux-gnu:"*) ;;
        *) export LD_LIBRARY_PATH="$_affordgen_vk/usr/lib/x86_64-linux-gnu${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;;
    esac
fi
unset _affordgen_vk

# No code may download anything at run time: make Hugging Face libraries fail fast instead of retrying.
export HF_HUB_OFFLINE=1
