"""Decision: observation value map, FAVM, waypoint selection, language prior, instruction parsing, navigator systems."""
