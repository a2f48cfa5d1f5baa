"""Pictures of a run and files for the viewers, from its H5MD file: ``frames`` reads the file,
``render`` draws frames and films (``lsm render``), ``export`` writes XDMF, VTK and extended XYZ
for ParaView and OVITO (``lsm export``)."""
