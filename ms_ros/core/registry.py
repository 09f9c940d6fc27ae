"""Segmentation methods by name: the one table the tools and the node share."""
import importlib

# name -> (module, class). Imported lazily so that a method's dependencies load
# only when it is used.
METHODS = {
    'sim': ('ms_ros.core.sim', 'RobustSIMSegmenter'),
    'factorization': ('ms_ros.core.factorization', 'CosteiraKanadeSegmenter'),
    'pda-translational': ('ms_ros.core.pda_segmenters', 'PDATranslational2D'),
    'pda-similarity': ('ms_ros.core.pda_segmenters', 'PDASimilarity2D'),
    'pda-affine': ('ms_ros.core.pda_segmenters', 'PDAAffine2D'),
    'pda-3d-translational': ('ms_ros.core.pda_segmenters', 'PDATranslational3D'),
    'pda-fundamental': ('ms_ros.core.pda_segmenters', 'PDAFundamental'),
    'pda-homography': ('ms_ros.core.pda_segmenters', 'PDAHomography'),
}

DEFAULT_METHOD = 'sim'


def segmenter_class(name):
    """The estimator class registered under name; ValueError naming the choices otherwise."""
    try:
        module_name, class_name = METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}") from None
    return getattr(importlib.import_module(module_name), class_name)


def make_segmenter(name=DEFAULT_METHOD, **params):
    """A new, unfitted estimator of the named method."""
    return segmenter_class(name)(**params)
