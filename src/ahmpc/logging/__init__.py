"""Recording of episodes (rerun .rrd files)."""
