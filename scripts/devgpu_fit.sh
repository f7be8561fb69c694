#!/usr/bin/env bash
# After ../shared/devgpu/prepare.sh: makes the first set-up call fit the 64 MiB a call may carry
# (this checkout plus prepare.sh's 60 MiB part.00 is over it) by moving the tail of
# .devgpu/p1/part.00 beyond P1_MIB (default 52) into .devgpu/p2/part.005. setup.sh joins
# /tmp/dw/part.00 and then p2/part.* in name order (part.005 before part.01): the same bytes,
# the same checksum. Idempotent: does nothing when part.00 is already that small.
set -euo pipefail
cd "$(dirname "$0")/.."
keep=$(( ${P1_MIB:-52} * 1024 * 1024 ))
p1=.devgpu/p1/part.00
[ -f "$p1" ] || { echo "no $p1: run bash ../shared/devgpu/prepare.sh first" >&2; exit 2; }
size=$(stat -c %s "$p1")
if [ "$size" -le "$keep" ]; then echo "$p1 is $size bytes: nothing to move"; exit 0; fi
[ -e .devgpu/p2/part.005 ] && { echo ".devgpu/p2/part.005 exists but $p1 is still large: rerun prepare.sh" >&2; exit 2; }
before=$(cat "$p1" .devgpu/p2/part.0* | sha256sum)
tail -c +$(( keep + 1 )) "$p1" > .devgpu/p2/part.005
head -c "$keep" "$p1" > "$p1.tmp" && mv "$p1.tmp" "$p1"
after=$(cat "$p1" .devgpu/p2/part.0* | sha256sum)
[ "$before" = "$after" ] || { echo "split changed the bytes" >&2; exit 1; }
du -sh .devgpu/p1 .devgpu/p2
