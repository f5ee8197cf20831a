"""An RTSP camera for the tests: GStreamer's RTSP server (gst-rtsp-server, from Debian) serving
its test pattern as H.264 (x264, baseline profile, a key frame every second) at
rtsp://127.0.0.1:PORT/cam. Prints the port it got (port 0: the system's choice) and serves
until killed. Run with Debian's python3 (python3-gi).

    /usr/bin/python3 tests/camera/rtsp_server.py [WIDTH HEIGHT FPS]
"""
import sys

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402

w, h, fps = (int(x) for x in (sys.argv[1:4] if len(sys.argv) >= 4 else (640, 480, 15)))
Gst.init(None)
server = GstRtspServer.RTSPServer()
server.set_address("127.0.0.1")
server.set_service("0")
factory = GstRtspServer.RTSPMediaFactory()
factory.set_launch(
    f"( videotestsrc is-live=true pattern=ball ! video/x-raw,width={w},height={h},framerate={fps}/1 "
    f"! x264enc tune=zerolatency speed-preset=ultrafast key-int-max={fps} "
    "! video/x-h264,profile=baseline ! rtph264pay name=pay0 pt=96 config-interval=1 )"
)
factory.set_shared(True)
server.get_mount_points().add_factory("/cam", factory)
if server.attach(None) == 0:
    sys.exit("cannot listen")
print(server.get_bound_port(), flush=True)
GLib.MainLoop().run()
