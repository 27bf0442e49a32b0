"""The eleven powertrain specifications of the thesis, one TOML file each."""
