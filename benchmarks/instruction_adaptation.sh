#!/usr/bin/env bash
# Issue-4 measurements with the zoo policies, FetchReach then FetchPush: symbolic places (one
# demonstration per place, 8 in all), continuous codes (8 demonstrations, 100 unseen codes) and
# English (one phrasing per corner place; 96 unseen paraphrases), each with out-of-domain
# instructions that must be refused. The leave-one-out estimate is made for the codes (a
# symbolic set has none, and the English one's corners leave nothing to interpolate from).
# Writes benchmarks/results/adapt_*/summary.json
# (FetchReach: adapt_places, adapt_codes, adapt_english; FetchPush: adapt_push_*).
set -euo pipefail
cd "$(dirname "$0")/.."
G=.venv/bin/goalmap
for task in reach push; do
  prefix=""
  if [ "$task" = push ]; then prefix=push_; fi
  out=benchmarks/results/adapt_$prefix
  $G adapt recipes/fetch_$task.yaml --demos fetch_${task}_places_train8.jsonl \
     --eval fetch_${task}_places_eval.jsonl --episodes-per-instruction 13 --no-leave-one-out --out ${out}places
  $G adapt recipes/fetch_$task.yaml --demos fetch_${task}_codes_train.jsonl \
     --eval fetch_${task}_codes_test.jsonl --out ${out}codes
  $G adapt recipes/fetch_$task.yaml instructions.encoder=language --demos fetch_${task}_english_train.jsonl \
     --eval fetch_${task}_english_test.jsonl --no-leave-one-out --out ${out}english
done
