#!/bin/bash
# benches/peers.sh -- shearlab and the peer DEM codes on the identical workload, side by side.
#
#   benches/peers.sh [-p PEERS_DIR] [-r REPS] [-n "1000 10000"] [-c "lmp25-hh-np1 lmp25-hh-np2"] [-t "1 2"]
#
# The workload is the peers' (../shared/bench/peers/README.md): the LAMMPS data files
# PEERS_DIR/data/start_N.data (periodic cube, Hertz + Mindlin history, mu = 0.5, e = 0.5,
# dt = 0.1 x Rayleigh, skin 0.5 R0, 2 000 steps). shearlab steps the same file through
# `shearlab bench --data` (periodic on all axes). Within each repetition the runs alternate:
# shearlab on each thread count, then each peer configuration, so slow drifts of a shared
# machine hit all of them alike; the medians and the ratios come from one run of this script.
#
# Set-up, once (registries only, ~5 min):
#   cp -r ../shared/bench/peers /tmp/peers && /tmp/peers/setup_peers.sh
#   cargo build --release
# Rows go to PEERS_DIR/results/side_by_side.tsv; the table is printed at the end.
set -eu
ROOT=$(cd "$(dirname "$(readlink -f "$0")")/.." && pwd)
PEERS=/tmp/peers
REPS=3
SIZES="1000 10000"
CONFIGS="lmp25-hh-np1 lmp25-hh-np2"
THREADS="1 2"
STEPS=${STEPS:-2000}
while getopts "p:r:n:c:t:" o; do case $o in
  p) PEERS=$OPTARG;; r) REPS=$OPTARG;; n) SIZES=$OPTARG;; c) CONFIGS=$OPTARG;; t) THREADS=$OPTARG;;
  *) sed -n 2,20p "$0"; exit 2;;
esac; done
BIN=$ROOT/target/release/shearlab
[ -x "$BIN" ] || { echo "no $BIN: run 'cargo build --release' first" >&2; exit 1; }
[ -x "$PEERS/run_peers.sh" ] || { echo "no peer harness in $PEERS: cp -r ../shared/bench/peers $PEERS && $PEERS/setup_peers.sh" >&2; exit 1; }
TSV=$PEERS/results/side_by_side.tsv
PEER_TSV=$PEERS/results/side_by_side_peers.tsv
mkdir -p "$PEERS/results" "$PEERS/logs"
START=$(date +%s)
[ -f "$TSV" ] || printf "date\tstart\tconfig\tN\tsteps\trep\twall_s\tpps\tmaxrss_kB\tZ\n" > "$TSV"
for N in $SIZES; do
  data=$PEERS/data/start_$N.data
  [ -f "$data" ] || { echo "missing $data (run $PEERS/prep_all.sh $N)" >&2; exit 1; }
  for rep in $(seq 1 "$REPS"); do
    for t in $THREADS; do
      json=$PEERS/logs/shearlab_${N}_t${t}_r$rep.json
      /usr/bin/time -f "%M" -o "$json.mem" "$BIN" bench --data "$data" --steps "$STEPS" --threads "$t" --no-estimates --json "$json" > "$json.out" 2>&1
      python3 - "$json" "$json.mem" "$START" "shearlab-t$t" "$N" "$rep" >> "$TSV" <<'EOF'
import json, sys, datetime
f, mem, start, cfg, n, rep = sys.argv[1:]
row = json.load(open(f))[0]
rss = open(mem).read().split()[-1]
print("\t".join(str(x) for x in [datetime.datetime.now().isoformat(timespec="seconds"), start, cfg, n, row["steps"], rep,
      "%.6g" % row["wall_seconds"], "%.6g" % row["particle_steps_per_second"], rss, "%.4g" % row["contacts_per_particle"]]))
EOF
      tail -1 "$TSV" | awk -F'\t' '{printf "  %-15s N=%-6s rep=%s wall=%ss pps=%s rss=%skB Z=%s\n",$3,$4,$6,$7,$8,$9,$10}' >&2
    done
    for cfg in $CONFIGS; do
      RESULTS_TSV=$PEER_TSV STEPS=$STEPS "$PEERS/run_peers.sh" -r 1 -n "$N" -c "$cfg" -w 0 -q 99 > /dev/null
      # run_peers.sh appends one row: date config N steps rep wall pps maxrss ... Z0 Z1 (cols 19-20)
      tail -1 "$PEER_TSV" | awk -F'\t' -v s="$START" -v r="$rep" 'BEGIN{OFS="\t"}{print $1,s,$2,$3,$4,r,$6,$7,$8,$20}' >> "$TSV"
      tail -1 "$TSV" | awk -F'\t' '{printf "  %-15s N=%-6s rep=%s wall=%ss pps=%s rss=%skB Z=%s\n",$3,$4,$6,$7,$8,$9,$10}' >&2
    done
  done
done
python3 - "$TSV" "$START" <<'EOF'
import sys, statistics, collections
tsv, start = sys.argv[1], sys.argv[2]
rows = [l.rstrip("\n").split("\t") for l in open(tsv)][1:]
rows = [r for r in rows if r[1] == start and r[7]]
by = collections.defaultdict(list)
for r in rows:
    by[(r[2], int(r[3]))].append(r)
print(f"# side by side, {rows[0][0][:10] if rows else ''}: median particle-steps/s of {max((len(v) for v in by.values()), default=0)} runs each")
print(f"{'config':<15} {'N':>7} {'median':>10} {'min':>10} {'max':>10} {'Z':>6} {'kB/grain':>9} {'vs lmp25-hh same cores':>24}")
for (cfg, n), v in sorted(by.items(), key=lambda kv: (kv[0][1], kv[0][0])):
    pps = sorted(float(r[7]) for r in v)
    med = statistics.median(pps)
    kb = statistics.median(float(r[8]) for r in v) / n
    cores = cfg[-1]
    ref = by.get((f"lmp25-hh-np{cores}", n))
    ratio = f"{med / statistics.median(float(r[7]) for r in ref):.2f}x" if ref and not cfg.startswith("lmp25-hh") else ""
    print(f"{cfg:<15} {n:>7} {med/1e6:>9.2f}M {pps[0]/1e6:>9.2f}M {pps[-1]/1e6:>9.2f}M {v[0][9]:>6} {kb:>9.2f} {ratio:>24}")
# kB/grain above is the whole process's peak RSS over N (the binary and its libraries
# included); the marginal figure between the smallest and the largest N is what a grain costs.
sizes = sorted({n for _, n in by})
if len(sizes) > 1:
    print(f"# marginal resident memory per grain between N = {sizes[0]} and N = {sizes[-1]}:")
    for cfg in sorted({c for c, _ in by}):
        a, b = by.get((cfg, sizes[0])), by.get((cfg, sizes[-1]))
        if a and b:
            ra = statistics.median(float(r[8]) for r in a)
            rb = statistics.median(float(r[8]) for r in b)
            print(f"{cfg:<15} {(rb - ra) / (sizes[-1] - sizes[0]):.2f} kB/grain")
EOF
