# Sourced by the *_default.sh scripts: `timed NAME CMD...` runs CMD, then records its wall
# time under NAME in $TIMES (a results JSON with the script's own command, revision and
# preset). The revision is the one the stage started at (the code that ran), so that edits
# made while a long stage runs do not mark its record. Needs OHIL-side Python in $PY and the
# calling script's name in $SCRIPT (and in $SCRIPT_ENV any variables it was run with, e.g.
# "BODY=verifier ", so that the recorded command reproduces the run). Its locals carry a
# prefix of their own: bash scoping is dynamic, so a plain `name` here would be the `name`
# that CMD (a shell function) reads.
timed() {
  local _timed_name=$1
  shift
  local _timed_start=$SECONDS
  local _timed_rev
  _timed_rev=$($PY -c 'from ohil.provenance import git_rev; print(git_rev())')
  "$@"
  $PY - "$TIMES" "$_timed_name" "$((SECONDS - _timed_start))" "$*" "${SCRIPT_ENV:-}bash $SCRIPT" "$_timed_rev" <<'PYEOF'
import fcntl, json, sys
from pathlib import Path
from ohil.config import save_json
from ohil.provenance import provenance
path, name, seconds, command, script, rev = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5], sys.argv[6]
with open(f"{path}.lock", "w") as lock:  # stages may finish side by side
    fcntl.flock(lock, fcntl.LOCK_EX)
    old = json.loads(Path(path).read_text()) if Path(path).exists() else {"stages": {}}
    out = {**provenance(None, "default", f"{script} --out {path}"), "stages": old["stages"]}
    out["stages"][name] = {"seconds": seconds, "command": command, "git_rev": rev}
    out["git_rev"] = rev
    save_json(path, out)
Path(f"{path}.lock").unlink(missing_ok=True)
PYEOF
}
