"""The firmware toolchain: from a design file to a sealed fixed-point image, its fidelity, the
float reference and the C code generator."""
