"""The ReSkin magnetometer skin: frame decoding, serial driver, simulator, daemon.

- :mod:`.framing` -- ``FrameDecoder`` / ``AsciiFrameDecoder``: ``feed(bytes)
  -> Decoded`` (readings (n, 20) float32 in binary order, counts, health);
  ``encode_binary`` / ``encode_ascii`` for the firmware's side.
- :mod:`.driver` -- ``ReskinSerial(port, fmt)``: ``open()``, ``read() ->
  ReadingBatch`` with host timestamps; survives unplug/replug.
- :mod:`.sim` -- ``SimulatedSkin(seed, board, contact, clock)``: 400 Hz of
  realistic readings, also as frame bytes.
- :mod:`.wire` -- a batch as the ``reskin`` stream's arrays
  (``batch_arrays``), and the same bytes packed straight from a few decoded
  frames' values (``packed_batch``: the daemon's 400 Hz path).
- :mod:`.daemon` -- ``ReskinDaemon`` and ``build(config, world)`` for
  ``singulate daemons``.

A real board, without the daemon::

    from hw_daemons.reskin.driver import ReskinSerial
    with ReskinSerial("/dev/serial/by-id/usb-Adafruit_QT_Py_M0-if00") as skin:
        batch = skin.read()          # whatever arrived, decoded
        batch.readings, batch.t_mono, skin.decoder.totals

Importing this package imports nothing heavy; import the submodules.
"""
