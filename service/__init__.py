"""hysid's zenoh identification service (installed as `hysid_service`): schema, store, server, client."""
