"""The rigidswarm wire protocol: key space (`wire.keys`), message types (`wire.messages`),
msgpack framing with validation (`wire.codec`), Zenoh sessions (`wire.session`), membership and
access control (`wire.trust`) and the router process (`python -m rigidswarm.wire.router`)."""
