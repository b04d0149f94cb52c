"""The live view (thesis section 4.3): a local web page that shows a backend's frames as they are
rendered and steers the camera (`rtbench view`), and the scripted orbit that measures it
(experiment `interactive`, Table 5.1).

protocol: the messages; render: frames of the orbit camera; encode: JPEG/PNG; server: the
stages and the aiohttp server; bench: the scripted client and the measurement.
"""
