"""The robot side: what runs beside real hardware (or the sim twin that plays it). It loads
exported artifacts and speaks to a robot over the wire; it imports neither MJX nor `envs`."""
