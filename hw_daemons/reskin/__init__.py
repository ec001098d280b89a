"""The ReSkin magnetometer skin: frame decoding, serial driver, simulator, daemon."""
