"""league_db: the durable league store."""
