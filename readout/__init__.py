"""Forward models of the RFPMT detector chain and the reconstruction of anode positions."""
