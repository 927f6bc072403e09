# SPDX-License-Identifier: MIT
# Sourced at the top of a script that runs for hours: `source "$here/scripts/run_from_copy.sh" NAME "$@"`
# (with `here` the source tree). Bash reads a script as it executes it, so an edit of the file in
# the source tree would change what a running job does next (or break it mid-line); the script
# therefore re-executes itself from a private copy, which removes itself once started. Files of
# the tree (configs, other scripts) are found through $here, exported as P3D_HERE.
_p3d_var=P3D_RUNNING_COPY_$1
shift
if [[ -z ${!_p3d_var:-} ]]; then
  _p3d_copy=$(mktemp "${TMPDIR:-/tmp}/p3d_$(basename "$0").XXXXXX")
  cp "$0" "$_p3d_copy"
  export "$_p3d_var=1" P3D_HERE="$here"
  exec bash "$_p3d_copy" "$@"
fi
rm -f "$0"
unset _p3d_var
