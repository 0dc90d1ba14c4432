"""On top of the engine, the policies and the nodes: one episode's trajectory and summary
(:mod:`.rollout`), the encounter tables (:mod:`.encounters`), reports (:mod:`.report`),
plots (:mod:`.plots`) and the paper's benchmark (:mod:`.benchmark`).

Nothing is imported here, so that e.g. :mod:`.rollout` loads without matplotlib."""
