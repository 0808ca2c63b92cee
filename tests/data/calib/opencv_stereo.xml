<?xml version="1.0"?>
<opencv_storage>
<imageSize>
  1280 720</imageSize>
<cameraMatrix1 type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    702.31 0 641.27 0 701.95 359.84 0 0 1</data></cameraMatrix1>
<distCoeffs1 type_id="opencv-matrix">
  <rows>1</rows>
  <cols>8</cols>
  <dt>d</dt>
  <data>
    -0.1712 0.0254 0.00031 -0.00047 0 0.0011 -0.0004 0.0002</data></distCoeffs1>
<cameraMatrix2 type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    699.87 0 636.02 0 699.62 362.11 0 0 1</data></cameraMatrix2>
<distCoeffs2 type_id="opencv-matrix">
  <rows>1</rows>
  <cols>8</cols>
  <dt>d</dt>
  <data>
    -0.1689 0.0231 -0.00022 0.00018 0 0.0009 -0.0003 0.0001</data></distCoeffs2>
<R type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    0.9999575 -0.00201796618 -0.00899584853 0.00198196649 0.99999 -0.00400893259 0.00900384847 0.00399093274 0.9999515</data></R>
<T type_id="opencv-matrix">
  <rows>3</rows>
  <cols>1</cols>
  <dt>d</dt>
  <data>
    -0.11983 0.000412 -0.000967</data></T>
</opencv_storage>
