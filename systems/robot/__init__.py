"""Robot: the simulated Go2 plant, the Go2 SDK link, the RealSense source and recording."""
