#!/usr/bin/env bash
# Checks that every repository path the documentation cites exists: in README.md, docs/*.md, tools/**/README.md
# and the crates', assets' and fixtures' README.md files, every relative Markdown link target (resolved from the
# page's folder) and every `backticked` path that starts with a top-level folder of the repository (crates/,
# docs/, fixtures/, assets/, configs/, scripts/, tools/, .ci/; resolved from the root). Paths with wildcards or
# placeholders (*, {, <, XX) are skipped. Prints each missing path with the page that cites it; exits 1 if any.
#   scripts/check-doc-paths.sh [--expect PATH]...   PATH: a page another change will add (reported, not failed)
set -euo pipefail
cd "$(dirname "$0")/.."

declare -A expected=()
while [ $# -gt 0 ]; do
  case "$1" in
    --expect) expected["$2"]=1; shift 2 ;;
    *) echo "usage: $0 [--expect PATH]..." >&2; exit 2 ;;
  esac
done

pages=(README.md docs/*.md assets/README.md crates/*/README.md)
while IFS= read -r f; do pages+=("$f"); done < <(find fixtures tools -name README.md | sort)

missing=0 checked=0
report() { # page, cited path, resolved path
  local norm
  norm=$(realpath -m --relative-to=. "$3")
  if [ -e "$3" ]; then return; fi
  if [ -n "${expected[$norm]:-}" ]; then
    echo "expected (not yet in the tree): $norm (cited by $1)"
    return
  fi
  echo "missing: $2 (cited by $1)"
  missing=$((missing + 1))
}

for page in "${pages[@]}"; do
  dir=$(dirname "$page")
  # Markdown links [text](target): relative targets only, anchors stripped.
  while IFS= read -r target; do
    target=${target%%#*}
    case "$target" in ''|http://*|https://*|mailto:*) continue ;; esac
    checked=$((checked + 1))
    report "$page" "$target" "$dir/$target"
  done < <(grep -oE '\]\([^) ]+\)' "$page" | sed -E 's/^\]\((.*)\)$/\1/')
  # `paths`: the first word of a backticked span that starts with a top-level folder.
  while IFS= read -r span; do
    path=${span%% *}
    path=${path%%:[0-9]*}
    path=${path%[.,;:)]}
    case "$path" in *'*'*|*'{'*|*'<'*|*XX*|*NNNN*) continue ;; esac
    checked=$((checked + 1))
    report "$page" "$path" "$path"
  done < <(grep -oE '`(crates|docs|fixtures|assets|configs|scripts|tools|\.ci)/[^`]*`' "$page" | tr -d '`')
done

echo "check-doc-paths: $checked paths in ${#pages[@]} pages, $missing missing"
[ "$missing" -eq 0 ]
