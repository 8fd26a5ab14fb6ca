"""wristctl's controller: the command line, and (with the loop) the only owner of the zenoh session."""
