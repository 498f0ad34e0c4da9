"""Viser: renders `dsviz.products` as point clouds in a browser.

    server.py   Browser: owns the viser server and the scene, composes the panels
    panels.py   one class per GUI panel (playback, layers, style, matching curve, export)
    clouds.py   which depth a layer draws, how a colour mode paints it (products), poses, picking
    live.py     ViserObserver: the browser inside `dsviz train` (imports server; nothing imports it back)
    frames.py   a folder of frames -> entries, through the Predictor

Imports run one way: live -> server -> panels -> clouds -> products.
"""
