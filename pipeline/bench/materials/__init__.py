"""The bench's materials, one module each; a module sets ``MATERIAL`` to its parameter record class."""
