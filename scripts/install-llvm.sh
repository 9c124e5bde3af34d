#!/usr/bin/env bash
# Install Debian's libllvm19 for Mitsuba's LLVM variant, if it is missing and we can.
# Without it the Mitsuba reference falls back to scalar_rgb (slower, same results).
set -u
for candidate in /usr/lib/*/libLLVM-19.so* /usr/lib/llvm-19/lib/libLLVM*.so*; do
  [ -e "$candidate" ] && exit 0
done
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing libllvm19 (for Mitsuba's llvm_ad_rgb variant)"
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19) >/dev/null 2>&1 \
    || echo "warning: could not install libllvm19; Mitsuba will use scalar_rgb"
else
  echo "note: libllvm19 not found and cannot be installed here; Mitsuba will use scalar_rgb"
fi
exit 0
