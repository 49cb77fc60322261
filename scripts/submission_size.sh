#!/usr/bin/env bash
# How much a session's commits weigh against the submission limits (a session may land at most
# 256 MiB of diffs, added up as text over all its commits, and 512 MiB packed): for every commit
# since BASE, the bytes of each file it adds, removes or changes (old and new version both), so a
# 14 MB checkpoint committed, changed and removed again counts about four times. An upper bound
# for text files, the full size for binary ones. Checkpoints of runs in flight: commit them once,
# at the end of a session.
#
#   scripts/submission_size.sh BASE      e.g. the commit the session started from
set -euo pipefail
base=$1
total=0
for c in $(git rev-list --reverse "$base"..HEAD); do
  bytes=0
  while read -r _ _ old new _ path; do
    for blob in "$old" "$new"; do
      [[ "$blob" =~ ^0+$ ]] || bytes=$((bytes + $(git cat-file -s "$blob")))
    done
  done < <(git diff-tree -r --no-commit-id --raw --no-abbrev "$c")
  total=$((total + bytes))
  [ "$bytes" -lt 1000000 ] || printf '%s %6.1f MB  %s\n' "${c:0:7}" "$(echo "$bytes / 1000000" | bc -l)" "$(git log -1 --format=%s "$c" | cut -c1-70)"
done
printf 'total %.1f MiB over %d commits (limit 256 MiB); packed: %s\n' "$(echo "$total / 1048576" | bc -l)" \
  "$(git rev-list --count "$base"..HEAD)" "$(git rev-list --objects "$base"..HEAD | git pack-objects --stdout -q 2>/dev/null | wc -c | awk '{printf "%.1f MiB", $1/1048576}')"
