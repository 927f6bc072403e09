# SPDX-License-Identifier: MIT
# Sourced first by the shell tests of ctest: `source "$(dirname "$0")/../shell_test.sh" NAME`.
# Strict mode, a scratch folder $work removed on exit, and `fail MESSAGE` (one line naming the
# test on stderr, exit 1).
set -euo pipefail
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
_p3d_shell_test=$1
fail() { echo "$_p3d_shell_test test: $*" >&2; exit 1; }
