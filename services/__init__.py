"""pounce's services. Each talks to the others over Zenoh only (DESIGN.md, who may import whom)."""
