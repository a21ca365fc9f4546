"""Co-simulation: the system of components and connections (:mod:`.system`), the fmpy master that
runs it (:mod:`.master`), a scenario wired onto a system (:mod:`.experiment`), the same system
without FMUs (:mod:`.core_run`) and the SSP archive written from and read into a system
(:mod:`.ssp`)."""
