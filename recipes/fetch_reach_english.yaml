# FetchReach-v4 following English sentences (extra 'language'): the zoo's policy, a distance head
# on the spatial-language prior's embeddings of the 8 corner places' demonstrations.
# Try unseen phrasings: goalmap follow recipes/fetch_reach_english.yaml --instruction "I want the hand up high, far away on the left"
base: fetch_reach.yaml
instructions:
  encoder: language
  demonstrations: fetch_reach_english_train.jsonl
