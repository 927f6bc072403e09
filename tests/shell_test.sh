# SPDX-License-Identifier: MIT
# Sourced first by the shell tests of ctest: `source "$(dirname "$0")/../shell_test.sh" NAME`.
# Strict mode, a scratch folder $work removed on exit, `fail MESSAGE` (one line naming the test on
# stderr, exit 1), and the pieces the tests of the training chains share.
set -euo pipefail
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
_p3d_shell_test=$1
fail() { echo "$_p3d_shell_test test: $*" >&2; exit 1; }

# The shipped furniture view as a dataset in $work/data, listed as every split (the chains read
# the four lists); $sample is the shipped sample.
one_view_dataset() {  # source dir
  sample=$1/data/samples/front3d-furniture
  data=$work/data
  mkdir -p "$data"
  ln -s "$sample/synth-4-00000" "$data/synth-4-00000"
  ln -s "$sample/frustum_mask.npz" "$data/frustum_mask.npz"
  local list
  for list in train val test test_unseen_models; do echo synth-4-00000/0000 > "$data/${list}_list_3d.txt"; done
}

# A copy of the configs and scripts in $res, so a test can cut the configs short (the chains read
# the configs beside themselves, the binary from P3D_DATA_DIR: the same files).
copy_resources() {  # source dir
  res=$work/resources
  mkdir -p "$res"
  cp -r "$1/configs" "$1/scripts" "$res/"
}

# A config file of $res edited in place (e.g. cut short); fails when the edit changes nothing.
edit_config() {  # config name, sed expression, what it must change
  local file=$res/configs/$1.json before
  before=$(cat "$file")
  sed -E -i "$2" "$file"
  [[ $(cat "$file") != "$before" ]] || fail "configs/$1.json has no $3 to cut short"
}

# Every file below $1 with its digest: a rerun that repeats nothing leaves it unchanged.
digest() { (cd "$1" && find . -type f -print0 | sort -z | xargs -0 sha256sum); }
