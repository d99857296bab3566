<mujoco model="hopper">
  <compiler .../> <option timestep="0.002" .../> <default .../> <asset .../>
  <worldbody>
    <geom name="floor" type="plane" .../>
    <body name="torso" pos="0 0 {(p1 + p2) / 2}">
      <joint name="rootx" type="slide" axis="1 0 0"/> <joint name="rootz" type="slide" axis="0 0 1"/> <joint name="rooty" type="hinge" axis="0 1 0"/>
      <geom name="torso_geom" type="capsule" fromto="0 0 {p1} 0 0 {p2}" size="{p7}"/>   <!-- world z shown -->
      <body name="thigh">
        <joint name="thigh_joint" type="hinge" pos="0 0 {p2}" axis="0 -1 0" range="-150 0" .../>
        <geom name="thigh_geom" type="capsule" fromto="0 0 {p2} 0 0 {p3}" size="{p8}"/>
        <body name="leg">
          <joint name="leg_joint" type="hinge" pos="0 0 {p3}" axis="0 -1 0" range="-150 0" .../>
          <geom name="leg_geom" type="capsule" fromto="0 0 {p3} 0 0 {p4}" size="{p9}"/>
          <body name="foot">
            <joint name="foot_joint" type="hinge" pos="0 0 {p4}" axis="0 -1 0" range="-45 45" .../>
            <geom name="foot_geom" type="capsule" fromto="{p6} 0 {p4} {p5} 0 {p4}" size="{p10}"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator> <motor joint="thigh_joint" gear="200"/> <motor joint="leg_joint" gear="200"/> <motor joint="foot_joint" gear="200"/> </actuator>
</mujoco>
