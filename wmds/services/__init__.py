"""World model services: the team ontology, Object Database, Annotated 2D Grid, snapshots, and
the JAUS-style Transport Service with its PUBSUB extension. Robots and consoles use these, never
raw keys; they work on any `wmds.services.store.WorldStore` (a live node, or a REST client)."""
