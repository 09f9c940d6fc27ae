"""visualization_msgs/MarkerArray of segmented objects, and the object colour palette.

Frame: markers live in the header's frame (the camera optical frame: x right, y down, z forward),
on the plane z = 0 with x = u * scale, y = v * scale. The default scale of 1 mm per pixel lays a
640 x 480 frame out as a 0.64 m x 0.48 m sheet that RViz shows the right way up when looking
along +z, and keeps pixel distances readable in metres (1 m = 1000 px).
"""
import colorsys

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from msg_conversions.errors import ConversionError

# matplotlib's tab10: distinct and colour-blind friendly for the usual 2-5 objects.
_TAB10 = (
    (0.122, 0.467, 0.706), (1.000, 0.498, 0.055), (0.173, 0.627, 0.173), (0.839, 0.153, 0.157),
    (0.580, 0.404, 0.741), (0.549, 0.337, 0.294), (0.890, 0.467, 0.761), (0.498, 0.498, 0.498),
    (0.737, 0.741, 0.133), (0.090, 0.745, 0.812),
)
OUTLIER_COLOUR = (0.6, 0.6, 0.6)
TEXT_NS_SUFFIX = '/labels'


def object_colour(object_id):
    """Stable (r, g, b) floats in [0, 1] for an object id: tab10, then golden-angle hues; grey for -1."""
    object_id = int(object_id)
    if object_id < 0:
        return OUTLIER_COLOUR
    if object_id < len(_TAB10):
        return _TAB10[object_id]
    hue = (object_id * 0.618033988749895) % 1.0
    return tuple(float(c) for c in colorsys.hsv_to_rgb(hue, 0.75, 0.95))


def object_colour_bgr8(object_id):
    """object_colour as an OpenCV (b, g, r) int tuple for debug images."""
    r, g, b = object_colour(object_id)
    return (int(round(b * 255)), int(round(g * 255)), int(round(r * 255)))


def objects_to_markers(object_ids, points_uv_list, header, colours=None, ns='ms_ros',
                       scale=0.001, point_size_px=4.0, text_size_px=24.0):
    """MarkerArray: DELETEALL, then per object a POINTS marker (ns, id = object id) of its (P,2) pixel
    features and a TEXT_VIEW_FACING label (ns + '/labels', same id) above their centroid.

    scale is metres per pixel (see the module docstring for the frame); NaN points are skipped.
    """
    object_ids = [int(i) for i in object_ids]
    points_uv_list = list(points_uv_list)
    if len(points_uv_list) != len(object_ids):
        raise ConversionError(
            f'{len(object_ids)} object ids but {len(points_uv_list)} point sets')
    if colours is not None and len(colours) != len(object_ids):
        raise ConversionError(f'{len(object_ids)} object ids but {len(colours)} colours')
    out = MarkerArray()
    clear = Marker(header=header, ns=ns, id=0, action=Marker.DELETEALL)
    markers = [clear]
    for k, (oid, uv) in enumerate(zip(object_ids, points_uv_list)):
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        uv = uv[np.all(np.isfinite(uv), axis=1)]
        xy = uv * scale
        r, g, b = object_colour(oid) if colours is None else colours[k][:3]
        colour = ColorRGBA(r=float(r), g=float(g), b=float(b), a=1.0)
        points = Marker(header=header, ns=ns, id=oid, type=Marker.POINTS, action=Marker.ADD)
        points.pose.orientation.w = 1.0
        points.scale.x = points.scale.y = float(point_size_px * scale)
        points.color = colour
        points.points = [Point(x=x, y=y, z=0.0) for x, y in xy.tolist()]
        markers.append(points)
        text = Marker(header=header, ns=ns + TEXT_NS_SUFFIX, id=oid, type=Marker.TEXT_VIEW_FACING,
                      action=Marker.ADD)
        cx, cy = (xy.mean(axis=0) if len(xy) else (0.0, 0.0))
        # Above the points in the image (smaller v), so the label does not hide them.
        top = float(xy[:, 1].min()) if len(xy) else 0.0
        text.pose.position.x = float(cx)
        text.pose.position.y = top - float(text_size_px * scale)
        text.pose.orientation.w = 1.0
        text.scale.z = float(text_size_px * scale)
        text.color = colour
        text.text = f'object {oid} ({len(xy)})'
        markers.append(text)
    out.markers = markers
    return out


def markers_to_objects(msg, scale=0.001):
    """Inverse of objects_to_markers: {object id: (P,2) pixel coords} from the POINTS markers."""
    objects = {}
    for marker in msg.markers:
        if marker.type == Marker.POINTS and marker.action == Marker.ADD:
            xy = np.array([(p.x, p.y) for p in marker.points], dtype=float).reshape(-1, 2)
            objects[int(marker.id)] = xy / scale
    return objects
