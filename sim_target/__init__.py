"""sim_target: the virtual TMS320C31-style DSP/DAQ board and the hydraulic plant behind it."""
