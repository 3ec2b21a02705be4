"""hfv-cosim: FMI 2.0 co-simulation of the global neural DSC of a hypersonic flight vehicle."""
