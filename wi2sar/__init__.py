"""wi2sar: drone-borne Wi-Fi direction finding with a 3D-printed Luneburg lens.

Stages (data flows one way; a lower stage never imports a higher one):

    spec -> optics -> template -> array / doa -> runtime -> flight -> sim -> mission

``wi2sar.frames`` and ``wi2sar.errors`` are shared by every stage.
"""

__version__ = "0.1.0"
