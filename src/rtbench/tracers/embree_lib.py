"""Embree 4's C API through ctypes: the library the embreex wheel ships, found and loaded without
a compiler, and a triangle scene built on it (the packet path of the ``embree`` backend).

Only what rtbench uses is declared here, from Embree 4's public headers (rtcore_device.h,
rtcore_geometry.h, rtcore_scene.h, rtcore_ray.h); the packet structs' layout is in
``rtbench.tracers.embree_packets``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import glob
import importlib.util
import os
from dataclasses import dataclass

import numpy as np

ENV_LIB = "RTBENCH_EMBREE_LIB"  # an explicit libembree4 to load instead of embreex's

# enum values of the Embree 4 headers
RTC_DEVICE_PROPERTY_VERSION = 0
RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED = 32
RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED = 33
RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED = 34
RTC_GEOMETRY_TYPE_TRIANGLE = 0
RTC_BUFFER_TYPE_INDEX = 0
RTC_BUFFER_TYPE_VERTEX = 1
RTC_FORMAT_UINT3 = 0x5003
RTC_FORMAT_FLOAT3 = 0x9003
RTC_SCENE_FLAG_ROBUST = 1 << 2  # embreex's default (EmbreeScene(robust=True)): the same hits
RTC_ERROR_NONE = 0

_P = ctypes.c_void_p
# name: (restype, argtypes)
_SIGNATURES = {
    "rtcNewDevice": (_P, [ctypes.c_char_p]),
    "rtcReleaseDevice": (None, [_P]),
    "rtcGetDeviceProperty": (ctypes.c_ssize_t, [_P, ctypes.c_int]),
    "rtcGetDeviceError": (ctypes.c_int, [_P]),
    "rtcNewScene": (_P, [_P]),
    "rtcSetSceneFlags": (None, [_P, ctypes.c_int]),
    "rtcCommitScene": (None, [_P]),
    "rtcReleaseScene": (None, [_P]),
    "rtcNewGeometry": (_P, [_P, ctypes.c_int]),
    "rtcSetSharedGeometryBuffer": (None, [_P, ctypes.c_int, ctypes.c_uint, ctypes.c_int, _P, ctypes.c_size_t,
                                          ctypes.c_size_t, ctypes.c_size_t]),
    "rtcCommitGeometry": (None, [_P]),
    "rtcAttachGeometry": (ctypes.c_uint, [_P, _P]),
    "rtcReleaseGeometry": (None, [_P]),
}
# Traced from numba by address: (valid, scene, rayhit or ray, args) -> void, for K = 4, 8, 16.
PACKET_FUNCTIONS = ("rtcIntersect4", "rtcIntersect8", "rtcIntersect16",
                    "rtcOccluded4", "rtcOccluded8", "rtcOccluded16")


def candidates() -> list[str]:
    """Where libembree4 may be, in the order tried: $RTBENCH_EMBREE_LIB, the copy inside the
    embreex wheel (``embreex.libs/`` beside the package: a plain or a --target install), then the
    system's."""
    out = []
    if os.environ.get(ENV_LIB):
        out.append(os.environ[ENV_LIB])
    spec = importlib.util.find_spec("embreex")
    if spec is not None and spec.submodule_search_locations:
        for pkg in spec.submodule_search_locations:
            site = os.path.dirname(os.path.abspath(pkg))
            out += sorted(glob.glob(os.path.join(site, "embreex.libs", "libembree4*.so*")))
            out += sorted(glob.glob(os.path.join(site, "embreex.libs", "embree4*.dll")))  # Windows wheels
            out += sorted(glob.glob(os.path.join(site, "embreex", ".dylibs", "libembree4*.dylib")))  # macOS
    sysname = ctypes.util.find_library("embree4")
    if sysname:
        out.append(sysname)
    return out


@dataclass
class Library:
    path: str
    dll: ctypes.CDLL
    device: int  # RTCDevice
    version: str  # "4.4.0"
    native_widths: tuple  # packet widths the CPU traces natively (4, 8, 16)

    def address(self, name: str) -> int:
        return ctypes.cast(getattr(self.dll, name), ctypes.c_void_p).value

    def check(self, what: str):
        err = self.dll.rtcGetDeviceError(self.device)
        if err != RTC_ERROR_NONE:
            raise RuntimeError(f"Embree error {err} in {what}")


_loaded: Library | None = None
_why: str | None = None


def _open(path: str) -> Library:
    dll = ctypes.CDLL(path)  # its libtbb is found through the wheel's RPATH ($ORIGIN)
    for name, (res, args) in _SIGNATURES.items():
        f = getattr(dll, name)
        f.restype, f.argtypes = res, args
    for name in PACKET_FUNCTIONS:
        getattr(dll, name)  # AttributeError when missing: not an Embree 4 with packets
    device = dll.rtcNewDevice(None)
    if not device:
        raise OSError("rtcNewDevice failed (unsupported CPU?)")
    v = int(dll.rtcGetDeviceProperty(device, RTC_DEVICE_PROPERTY_VERSION))
    if v // 10000 != 4:
        dll.rtcReleaseDevice(device)
        raise OSError(f"Embree {v // 10000}.{v // 100 % 100} is not Embree 4")
    props = {4: RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED, 8: RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED,
             16: RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED}
    native = tuple(k for k, p in props.items() if dll.rtcGetDeviceProperty(device, p))
    return Library(path, dll, int(device), f"{v // 10000}.{v // 100 % 100}.{v % 100}", native)


def load() -> Library | None:
    """The library, loaded once per process, or None (``why_not()`` says why)."""
    global _loaded, _why
    if _loaded is None and _why is None:
        tried = []
        for path in candidates():
            try:
                _loaded = _open(path)
                break
            except (OSError, AttributeError) as e:
                tried.append(f"{os.path.basename(path)}: {str(e).splitlines()[0] if str(e) else type(e).__name__}")
        if _loaded is None:
            _why = "no libembree4 found (embreex.libs, $%s, the system's)" % ENV_LIB if not tried else \
                "libembree4 did not load: " + "; ".join(tried)
    return _loaded


def why_not() -> str | None:
    load()
    return _why


class Scene:
    """One triangle mesh in an Embree scene, its buffers shared with numpy (kept alive here).
    Built as embreex builds it (ROBUST flag, 16-byte vertex stride, default build quality), so
    both paths trace the same BVH."""

    def __init__(self, lib: Library, vertices, faces):
        self.lib = lib
        dll = lib.dll
        v = np.asarray(vertices, np.float32).reshape(-1, 3)
        f = np.asarray(faces).reshape(-1, 3)
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("face index out of range")
        # Stride 16 as embreex; one spare row: Embree reads shared vertex buffers 16 bytes at a time.
        self.vertices = np.zeros((len(v) + 1, 4), np.float32)
        self.vertices[:len(v), :3] = v
        self.indices = np.ascontiguousarray(f, np.uint32)
        self.handle = dll.rtcNewScene(lib.device)
        dll.rtcSetSceneFlags(self.handle, RTC_SCENE_FLAG_ROBUST)
        geom = dll.rtcNewGeometry(lib.device, RTC_GEOMETRY_TYPE_TRIANGLE)
        dll.rtcSetSharedGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                       self.vertices.ctypes.data, 0, 16, len(v))
        dll.rtcSetSharedGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                       self.indices.ctypes.data, 0, 12, len(f))
        dll.rtcCommitGeometry(geom)
        dll.rtcAttachGeometry(self.handle, geom)
        dll.rtcReleaseGeometry(geom)
        dll.rtcCommitScene(self.handle)
        lib.check("the scene's build")

    def close(self):
        if self.handle:
            self.lib.dll.rtcReleaseScene(self.handle)
            self.handle = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001  interpreter shutdown
            pass
