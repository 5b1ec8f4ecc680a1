"""evaluator: the cross-checkpoint matrix, ratings, matchmaking."""
