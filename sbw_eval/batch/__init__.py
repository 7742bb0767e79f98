"""Running scenarios: one episode (:mod:`.runner`) and whole sweeps (:mod:`.engine`)."""
