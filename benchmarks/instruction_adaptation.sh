#!/usr/bin/env bash
# Issue-4 measurements with the zoo policies, FetchReach then FetchPush: symbolic places (one demonstration per
# place, 8 in all) and continuous codes (8 demonstrations, 100 unseen codes), each with
# out-of-domain instructions that must be refused, and English (8 held-out places, one phrasing
# each; 96 unseen paraphrases). Writes benchmarks/results/adapt_*/summary.json.
set -euo pipefail
cd "$(dirname "$0")/.."
G=.venv/bin/goalmap
$G adapt recipes/fetch_reach.yaml --demos fetch_reach_places_train8.jsonl \
   --eval fetch_reach_places_eval.jsonl --episodes-per-instruction 13 --out benchmarks/results/adapt_places
$G adapt recipes/fetch_reach.yaml --demos fetch_reach_codes_train.jsonl \
   --eval fetch_reach_codes_test.jsonl --out benchmarks/results/adapt_codes
$G adapt recipes/fetch_reach.yaml instructions.encoder=language --demos fetch_reach_english_train.jsonl \
   --eval fetch_reach_english_test.jsonl --out benchmarks/results/adapt_english
# FetchPush with the zoo's Push policy: places (8, one demonstration each), codes, English (4 corners).
$G adapt recipes/fetch_push.yaml --demos fetch_push_places_train8.jsonl \
   --eval fetch_push_places_eval.jsonl --episodes-per-instruction 13 --out benchmarks/results/adapt_push_places
$G adapt recipes/fetch_push.yaml --demos fetch_push_codes_train.jsonl \
   --eval fetch_push_codes_test.jsonl --out benchmarks/results/adapt_push_codes
$G adapt recipes/fetch_push.yaml instructions.encoder=language --demos fetch_push_english_train.jsonl \
   --eval fetch_push_english_test.jsonl --out benchmarks/results/adapt_push_english
