# sim/: synthetic material database
