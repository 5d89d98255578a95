"""MCAP bags: the writer and recorder node, the reader, the analysis and the replay."""
