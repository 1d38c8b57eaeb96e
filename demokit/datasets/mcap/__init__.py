"""The MCAP backend: a directory of one MCAP file per episode; its writer, scanner and codecs."""
