"""shared service plumbing: Zenoh session, wire codec, keys, config, league_db client."""
