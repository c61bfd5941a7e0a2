"""Building blocks with no Config: the SPEC formulas, ensemble networks, Adam per seed,
replay, precision, random streams, pink noise, atomic files."""
