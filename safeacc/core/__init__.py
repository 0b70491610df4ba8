"""The proved core: the functions the proofs verify and every controller runs."""
