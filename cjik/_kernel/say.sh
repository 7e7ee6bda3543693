#!/bin/sh
# say.sh MESSAGE [START]: MESSAGE (with the seconds since START, a Unix time) on the
# terminal of the person installing cjik, and on stdout. pip shows a build's output only
# with -v, so without this the install compiles for minutes without a word; where there is
# no terminal (CI, a pipe) only stdout gets it. Never fails.
msg="$1"
if [ -n "$2" ]; then
  msg="$msg in $(( $(date +%s) - $2 )) s"
fi
{ printf '%s\n' "$msg" > /dev/tty; } 2>/dev/null || true
printf '%s\n' "$msg"
exit 0
