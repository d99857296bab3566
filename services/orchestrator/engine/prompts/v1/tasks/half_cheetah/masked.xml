<mujoco model="cheetah">
  <compiler .../> <option timestep="0.01" .../> <default .../> <asset .../>
  <worldbody>
    <geom name="floor" type="plane" .../>
    <body name="torso" pos="0 0 {height}">
      <joint name="rootx" type="slide"/> <joint name="rootz" type="slide"/> <joint name="rooty" type="hinge"/>
      <geom name="torso" type="capsule" fromto="{p1} 0 0 {p2} 0 0" size="{p17}"/>
      <geom name="head" type="capsule" fromto="{p2} 0 0 {p3} 0 {p4}" size="{p18}"/>
      <body name="bthigh" pos="{p1} 0 0">
        <joint name="bthigh" type="hinge" axis="0 1 0" range="-.52 1.05" .../>
        <geom name="bthigh" type="capsule" fromto="0 0 0 {p5} 0 {p6}" size="{p19}"/>
        <body name="bshin" pos="{p5} 0 {p6}">
          <joint name="bshin" type="hinge" .../>
          <geom name="bshin" type="capsule" fromto="0 0 0 {p7} 0 {p8}" size="{p20}"/>
          <body name="bfoot" pos="{p7} 0 {p8}">
            <joint name="bfoot" type="hinge" .../>
            <geom name="bfoot" type="capsule" fromto="0 0 0 {p9} 0 {p10}" size="{p21}"/>
          </body>
        </body>
      </body>
      <body name="fthigh" pos="{p2} 0 0">  <!-- front leg: p11..p16 and radii p22..p24, same structure -->
        ...
      </body>
    </body>
  </worldbody>
  <actuator> <motor joint="bthigh" gear="120"/> <motor joint="bshin" gear="90"/> <motor joint="bfoot" gear="60"/> <motor joint="fthigh" gear="120"/> <motor joint="fshin" gear="60"/> <motor joint="ffoot" gear="30"/> </actuator>
</mujoco>
