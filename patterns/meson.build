# patterns/: multiplexing codes, sample selection, schedules
