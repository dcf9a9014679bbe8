"""predictability-lab solver: the paper's grid MDPs, value iteration and predictable policies."""
