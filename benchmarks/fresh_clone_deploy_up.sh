#!/usr/bin/env bash
# A fresh clone of this repository in /tmp/fresh: deploy/setup, then deploy/up until the standings have
# ratings for both roles, then pounce status / down; times in /tmp/fresh_times.txt (issue 29 target).
# Usage: rm -rf /tmp/fresh && git clone -q . /tmp/fresh && bash benchmarks/fresh_clone_deploy_up.sh
cd /tmp/fresh
t0=$(date +%s)
echo "start $(date -u +%T)" > /tmp/fresh_times.txt
deploy/setup > /tmp/fresh_setup.log 2>&1
echo "setup_done $(( $(date +%s) - t0 )) s" >> /tmp/fresh_times.txt
t1=$(date +%s)
deploy/up > /tmp/fresh_up.log 2>&1 &
for i in $(seq 1 200); do
  sleep 5
  if grep -q "dashboard up: open" /tmp/fresh_up.log && ! grep -q "^url_seen" /tmp/fresh_times.txt; then echo "url_seen $(( $(date +%s) - t1 )) s" >> /tmp/fresh_times.txt; fi
  out=$(.venv/bin/pounce league standings --json 2>/dev/null)
  if echo "$out" | .venv/bin/python -c "import json,sys; rows=json.load(sys.stdin); sys.exit(0 if any(r.get('rating') is not None for r in rows) and {r['role'] for r in rows}=={'predator','prey'} else 1)" 2>/dev/null; then
    echo "standings_rated $(( $(date +%s) - t1 )) s" >> /tmp/fresh_times.txt; echo "$out" > /tmp/fresh_standings.json; break
  fi
done
.venv/bin/pounce status > /tmp/fresh_status.txt 2>&1; echo "status_rc $?" >> /tmp/fresh_times.txt
.venv/bin/pounce down > /tmp/fresh_down.log 2>&1
.venv/bin/pounce status --no-query > /dev/null 2>&1; echo "status_after_down_rc $?" >> /tmp/fresh_times.txt
echo "end $(date -u +%T)" >> /tmp/fresh_times.txt
