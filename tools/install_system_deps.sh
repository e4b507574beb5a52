#!/bin/sh
# System packages the project uses beyond Python: the Cortex-M4 cross compiler
# (arm-none-eabi-gcc, arm-none-eabi-size, arm-none-eabi-nm from Debian's gcc-arm-none-eabi)
# for the onboard policy's cross-compilation check and benchmark.
#
# Idempotent: does nothing when the tools are already there. Skips quietly (exit 0) when not
# root or when apt-get is missing; tests and benchmarks then skip the cross-compilation with a
# message. Logs to ${SAFEGIL_DEPS_LOG:-cache/install_system_deps.log}.
set -u

LOG="${SAFEGIL_DEPS_LOG:-cache/install_system_deps.log}"
mkdir -p "$(dirname "$LOG")" 2>/dev/null || LOG=/dev/null
log() { echo "$(date -u +%Y-%m-%dT%H:%M:%SZ) $*" >>"$LOG" 2>/dev/null || true; }

need=""
for tool in arm-none-eabi-gcc arm-none-eabi-size arm-none-eabi-nm; do
    command -v "$tool" >/dev/null 2>&1 || need="gcc-arm-none-eabi"
done
if [ -z "$need" ]; then
    log "arm-none-eabi toolchain present: nothing to do"
    exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
    log "not root: skipping $need (install it with: sudo apt-get install -y $need)"
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    log "no apt-get: skipping $need (install an arm-none-eabi toolchain by hand)"
    exit 0
fi
log "installing $need"
if DEBIAN_FRONTEND=noninteractive apt-get update >>"$LOG" 2>&1 \
   && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "$need" >>"$LOG" 2>&1; then
    log "installed $need"
else
    log "apt-get failed for $need (see above); cross-compilation checks will be skipped"
    echo "install_system_deps: could not install $need; see $LOG" >&2
fi
exit 0
