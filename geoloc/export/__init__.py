"""GIS deliverables for a placed photo: georeferenced COG GeoTIFF, GDAL VRT and QGIS ``.points`` with the
inlier GCPs, and GeoPackage layers of a run.

Every function takes the photo (a path or an array), the homography ``H`` from photo keypoints to reference
keypoints (pixel-centre convention of :mod:`geoloc.aligners.base`) and the reference's rasterio ``Affine`` +
CRS, so it serves the astronaut and UAV pipelines and ``geoloc align`` alike.
"""
