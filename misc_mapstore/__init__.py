"""What every process of a run shares: the protocol, the map store and its replicas, Rerun, Zenoh sessions."""
