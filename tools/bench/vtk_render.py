#!/usr/bin/python3
"""VTK side of tools/bench/cpu-render: render a voxstream HDF5 volume with
vtkFixedPointVolumeRayCastMapper using the same scene as `voxstream render`
(ParaView camera reset, "Cool to Warm" + linear opacity ramp, no shading (or,
with --shade, ShadeOn with vtkVolumeProperty's default coefficients, which voxstream's --shade
also uses), opacity unit distance 1, black background), time renWin.Render() and save
the 8-bit RGB image (row 0 = top).

Needs an X display for the OpenGL window (run it under `xvfb-run -a`);
Debian's python3-vtk9 has no EGL/OSMesa offscreen path.

    xvfb-run -a /usr/bin/python3 tools/bench/vtk_render.py FILE.h5:/density \
        --out-npy img.npy --out-json vtk.json [--frames 5 --threads 2 ...]
"""

import argparse
import json
import math
import os
import sys
import time

import h5py
import numpy as np

# ParaView's "Cool to Warm" end points (ColorSpace Diverging).
COOL = (0.23137254902, 0.298039215686, 0.752941176471)
WARM = (0.705882352941, 0.0156862745098, 0.149019607843)


def load_volume(spec):
    """spec = FILE.h5:/dataset -> (array (z,y,x) float32, spacing xyz, origin xyz)."""
    path, _, dset = spec.partition(":")
    dset = dset or "/density"
    with h5py.File(path, "r") as f:
        d = f[dset]
        arr = np.ascontiguousarray(d[...], dtype=np.float32)
        spacing = np.broadcast_to(np.asarray(d.attrs.get("spacing", 1.0), dtype=float), (3,)).copy()
        origin = np.broadcast_to(np.asarray(d.attrs.get("origin", 0.0), dtype=float), (3,)).copy()
    return arr, spacing, origin


def _rotate(v, axis, deg):
    """Rodrigues rotation of v about a unit axis by deg degrees (right-handed, as vtkTransform::RotateWXYZ)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    t = math.radians(deg)
    return v * math.cos(t) + np.cross(axis, v) * math.sin(t) + axis * np.dot(axis, v) * (1 - math.cos(t))


def expected_camera(dims_xyz, spacing, origin, azimuth, elevation, view_angle=30.0):
    """The camera from the benchmark's written convention (ParaView reset + Azimuth/Elevation/OrthogonalizeViewUp),
    computed independently of VTK so the VTK camera can be checked against it."""
    lo = origin
    hi = origin + (np.asarray(dims_xyz, float) - 1) * spacing
    center = (lo + hi) / 2
    radius = 0.5 * np.linalg.norm(hi - lo)
    dist = radius / math.sin(math.radians(view_angle) / 2)
    pos = center + np.array([0.0, 0.0, dist])
    up = np.array([0.0, 1.0, 0.0])
    # Azimuth: rotate the position about the view-up through the focal point.
    pos = center + _rotate(pos - center, up, azimuth)
    # Elevation: rotate about cross(-direction of projection, view-up) through the focal point.
    vpn = (pos - center) / np.linalg.norm(pos - center)
    pos = center + _rotate(pos - center, np.cross(vpn, up), elevation)
    # OrthogonalizeViewUp.
    vpn = (pos - center) / np.linalg.norm(pos - center)
    side = np.cross(up, vpn)
    side /= np.linalg.norm(side)
    up = np.cross(vpn, side)
    return {"position": pos.tolist(), "focal_point": center.tolist(), "view_up": up.tolist(),
            "view_angle": view_angle, "distance": dist, "radius": radius}


def render(spec, width=512, height=512, step=0.5, frames=5, threads=None, azimuth=0.0, elevation=0.0,
           out_npy=None, log=sys.stderr, shade=False):
    import vtk
    from vtk.util import numpy_support

    t0 = time.perf_counter()
    arr, spacing, origin = load_volume(spec)
    nz, ny, nx = arr.shape
    lo, hi = float(arr.min()), float(arr.max())
    img = vtk.vtkImageData()
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(*spacing)
    img.SetOrigin(*origin)
    flat = arr.reshape(-1)  # C order of (z,y,x): x fastest, as vtkImageData wants
    scalars = numpy_support.numpy_to_vtk(flat, deep=False, array_type=vtk.VTK_FLOAT)
    scalars.SetName("density")
    img.GetPointData().SetScalars(scalars)
    load_s = time.perf_counter() - t0

    ctf = vtk.vtkColorTransferFunction()
    ctf.SetColorSpaceToDiverging()
    ctf.AddRGBPoint(lo, *COOL)
    ctf.AddRGBPoint(hi, *WARM)
    otf = vtk.vtkPiecewiseFunction()
    otf.AddPoint(lo, 0.0)
    otf.AddPoint(hi, 1.0)

    prop = vtk.vtkVolumeProperty()
    prop.SetColor(ctf)
    prop.SetScalarOpacity(otf)
    if shade:
        prop.ShadeOn()
        prop.SetAmbient(0.1)
        prop.SetDiffuse(0.7)
        prop.SetSpecular(0.2)
        prop.SetSpecularPower(10.0)
    else:
        prop.ShadeOff()
    prop.SetInterpolationTypeToLinear()
    prop.SetScalarOpacityUnitDistance(1.0)

    mapper = vtk.vtkFixedPointVolumeRayCastMapper()
    mapper.SetInputData(img)
    mapper.SetAutoAdjustSampleDistances(0)
    mapper.SetLockSampleDistanceToInputSpacing(0)
    mapper.SetSampleDistance(step)
    mapper.SetInteractiveSampleDistance(step)
    mapper.SetImageSampleDistance(1.0)
    mapper.SetMinimumImageSampleDistance(1.0)
    mapper.SetMaximumImageSampleDistance(1.0)
    if threads:
        mapper.SetNumberOfThreads(int(threads))

    volume = vtk.vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(prop)

    ren = vtk.vtkRenderer()
    ren.SetBackground(0, 0, 0)
    ren.AddVolume(volume)
    win = vtk.vtkRenderWindow()
    win.SetOffScreenRendering(1)
    win.SetMultiSamples(0)
    win.SetSize(width, height)
    win.AddRenderer(ren)

    ren.ResetCamera()
    cam = ren.GetActiveCamera()
    cam.Azimuth(azimuth)
    cam.Elevation(elevation)
    cam.OrthogonalizeViewUp()
    ren.ResetCameraClippingRange()

    exp = expected_camera((nx, ny, nz), spacing, origin, azimuth, elevation)
    got = {"position": list(cam.GetPosition()), "focal_point": list(cam.GetFocalPoint()),
           "view_up": list(cam.GetViewUp()), "view_angle": cam.GetViewAngle(), "distance": cam.GetDistance(),
           "parallel": bool(cam.GetParallelProjection()), "clipping_range": list(cam.GetClippingRange())}
    dev = {
        "position": float(np.max(np.abs(np.subtract(got["position"], exp["position"])))),
        "focal_point": float(np.max(np.abs(np.subtract(got["focal_point"], exp["focal_point"])))),
        "view_up": float(np.max(np.abs(np.subtract(got["view_up"], exp["view_up"])))),
        "view_angle": abs(got["view_angle"] - exp["view_angle"]),
        "distance": abs(got["distance"] - exp["distance"]),
    }
    tol = 1e-6 * max(1.0, exp["distance"])
    camera_ok = (dev["position"] <= tol and dev["focal_point"] <= tol and dev["view_up"] <= 1e-9
                 and dev["view_angle"] <= 1e-9 and not got["parallel"])

    # Warm-up frame (builds the mapper's ushort copy, tables, OpenGL context), then timed frames.
    t0 = time.perf_counter()
    win.Render()
    warmup_ms = (time.perf_counter() - t0) * 1e3
    frame_ms = []
    for _ in range(frames):
        t0 = time.perf_counter()
        win.Render()
        frame_ms.append((time.perf_counter() - t0) * 1e3)

    grab = vtk.vtkWindowToImageFilter()
    grab.SetInput(win)
    grab.SetInputBufferTypeToRGB()
    grab.ReadFrontBufferOff()
    grab.Update()
    out = grab.GetOutput()
    w, h, _ = out.GetDimensions()
    rgb = numpy_support.vtk_to_numpy(out.GetPointData().GetScalars()).reshape(h, w, 3)
    rgb = np.ascontiguousarray(rgb[::-1])  # VTK rows start at the bottom
    if out_npy:
        np.save(out_npy, rgb)

    return {
        "vtk_version": vtk.vtkVersion.GetVTKVersion(),
        "mapper": mapper.GetClassName(),
        "render_window": win.GetClassName(),
        "threads": mapper.GetNumberOfThreads(),
        "sample_distance": mapper.GetSampleDistance(),
        "image_sample_distance": mapper.GetImageSampleDistance(),
        "auto_adjust_sample_distances": mapper.GetAutoAdjustSampleDistances(),
        "lock_sample_distance_to_input_spacing": mapper.GetLockSampleDistanceToInputSpacing(),
        "scalar_opacity_unit_distance": prop.GetScalarOpacityUnitDistance(),
        "shade": prop.GetShade(),
        # Hard-coded in vtkFixedPointVolumeRayCastHelper.h (rays stop when the 15-bit remaining opacity < 0xff);
        # not settable, so VTK terminates a little earlier than voxstream's --ert 0.998.
        "early_termination_opacity": 1 - 0xFF / 32768,
        "interpolation": prop.GetInterpolationTypeAsString(),
        "color_space": {vtk.VTK_CTF_RGB: "RGB", vtk.VTK_CTF_HSV: "HSV", vtk.VTK_CTF_LAB: "Lab",
                        vtk.VTK_CTF_DIVERGING: "Diverging"}.get(ctf.GetColorSpace(), ctf.GetColorSpace()),
        "tf_range": [lo, hi],
        "dims": [nx, ny, nz],
        "spacing": spacing.tolist(),
        "origin": origin.tolist(),
        "image_size": [w, h],
        "camera": got,
        "camera_expected": exp,
        "camera_max_abs_dev": dev,
        "camera_ok": bool(camera_ok),
        "load_s": load_s,
        "warmup_ms": warmup_ms,
        "frame_ms": frame_ms,
        "median_frame_ms": float(np.median(frame_ms)),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("input", help="FILE.h5:/dataset")
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--height", type=int, default=512)
    ap.add_argument("--step", type=float, default=0.5, help="SampleDistance (world units)")
    ap.add_argument("--frames", type=int, default=5, help="timed frames after one warm-up")
    ap.add_argument("--threads", type=int, default=0, help="mapper threads (0: VTK's default, all cores)")
    ap.add_argument("--azimuth", type=float, default=0.0)
    ap.add_argument("--elevation", type=float, default=0.0)
    ap.add_argument("--out-npy", help="write the RGB uint8 image (H,W,3), row 0 = top")
    ap.add_argument("--out-json", help="write timings and settings as JSON")
    ap.add_argument("--shade", action="store_true", help="ShadeOn (ambient 0.1, diffuse 0.7, specular 0.2, power 10)")
    a = ap.parse_args()
    res = render(a.input, a.width, a.height, a.step, a.frames, a.threads or None, a.azimuth, a.elevation, a.out_npy, shade=a.shade)
    text = json.dumps(res, indent=2)
    if a.out_json:
        tmp = a.out_json + ".tmp"
        with open(tmp, "w") as f:
            f.write(text + "\n")
        os.replace(tmp, a.out_json)
    else:
        print(text)


if __name__ == "__main__":
    main()
