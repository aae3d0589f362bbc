"""Flight control, pure: the paper's FESO, flatness maps, backstepping laws and the controller."""
