#!/bin/bash
# SPDX-License-Identifier: MIT
# The installed package as a user of it meets it: `cmake --install` into a fresh prefix, the
# installed program finds the configs and the shipped model there (not in the source tree), and a
# program of its own (examples/embed) built with find_package(Panoptic3D) reconstructs the shipped
# photo exactly as `panoptic3d reconstruct` does.
#   tests/install/run.sh BUILD_DIR SOURCE_DIR
source "$(dirname "$0")/../shell_test.sh" install
build=${1:?build dir}
src=${2:?source dir}
prefix=$work/prefix
cmake --install "$build" --prefix "$prefix" > "$work/install.log" || { cat "$work/install.log"; fail "cmake --install failed"; }
for f in bin/panoptic3d lib/libpanoptic3d_lib.a include/panoptic3d/reconstruct/photo.h \
         lib/cmake/Panoptic3D/Panoptic3DConfig.cmake share/panoptic3d/configs/cpu.json \
         share/panoptic3d/models/panoptic_cpu.pt share/panoptic3d/models/model2d_cpu.pt; do
  [[ -f $prefix/$f ]] || fail "$f not installed"
done
[[ ! -e $prefix/include/panoptic3d/cli ]] || fail "the command's own headers were installed"

photo=$src/data/samples/front3d-furniture/synth-4-00000/rgb_0000.png
"$prefix/bin/panoptic3d" reconstruct "$photo" --out "$work/cli" 2> "$work/cli.log" > /dev/null ||
  { cat "$work/cli.log"; fail "the installed panoptic3d reconstruct failed"; }
grep -q "model $prefix/share/panoptic3d/models/panoptic_cpu.pt loaded" "$work/cli.log" ||
  { cat "$work/cli.log"; fail "the installed program did not default to the installed model"; }
"$prefix/bin/panoptic3d" reconstruct --help | grep -q "=$prefix/share/panoptic3d/models/panoptic_cpu.pt" ||
  fail "--help does not name the installed model"
P3D_DATA_DIR=$work/elsewhere "$prefix/bin/panoptic3d" reconstruct --help | grep -q "=$work/elsewhere/models/panoptic_cpu.pt" ||
  fail "P3D_DATA_DIR does not override the installed folder"

cmake -S "$src/examples/embed" -B "$work/embed" -DCMAKE_PREFIX_PATH="$prefix" > "$work/configure.log" 2>&1 ||
  { cat "$work/configure.log"; fail "configuring examples/embed against the package failed"; }
cmake --build "$work/embed" -j2 > "$work/build.log" 2>&1 || { cat "$work/build.log"; fail "building examples/embed failed"; }
"$work/embed/reconstruct_photo" "$photo" "$work/mesh" > "$work/objects.txt" 2> "$work/embed.log" ||
  { cat "$work/embed.log"; fail "reconstruct_photo failed"; }
summary=$work/cli/rgb_0000/summary.json
want="$(jq '.objects | length' "$summary") objects, $(jq .triangles "$summary") triangles"
[[ $(head -1 "$work/objects.txt") == "$want" ]] || fail "reconstruct_photo printed '$(head -1 "$work/objects.txt")', the command's summary says '$want'"
[[ $(($(wc -l < "$work/objects.txt") - 1)) == "$(jq '.objects | length' "$summary")" ]] || fail "object lines"
for m in panoptic semantic instance; do
  cmp -s "$work/mesh_$m.ply" "$work/cli/rgb_0000/mesh_$m.ply" || fail "mesh_$m.ply differs from the command's"
done
set +e
"$work/embed/reconstruct_photo" "$work/absent.png" "$work/none" 2> "$work/missing.log"
rc=$?
set -e
[[ $rc == 2 && $(wc -l < "$work/missing.log") == 1 ]] && grep -q "absent.png" "$work/missing.log" ||
  fail "a missing photo: exit $rc, '$(cat "$work/missing.log")'"
echo "install test: package installed, its program and examples/embed agree ($want)"
