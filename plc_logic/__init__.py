"""PLC side: the data-block layout, codec, generated SCL/ST sources and the reference function block."""
