%YAML:1.0
---
M1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 702.31, 0, 641.27, 0, 701.95, 359.84, 0, 0, 1 ]
D1: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.1712, 0.0254, 0.00031, -0.00047, 0 ]
M2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 699.87, 0, 636.02, 0, 699.62, 362.11, 0, 0, 1 ]
D2: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.1689, 0.0231, -0.00022, 0.00018, 0 ]
