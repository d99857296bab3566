<mujoco model="ant">
  <compiler .../> <option .../> <default .../> <asset .../>
  <worldbody>
    ...
    <body name="torso" pos="0 0 {height}">
      <geom name="torso_geom" pos="0 0 0" size="{p1}" type="sphere"/>
      <joint name="root" type="free" .../>
      <!-- Front-left leg (other 3 legs use mirrored signs) -->
      <body name="front_left_leg" pos="0 0 0">
        <geom fromto="0 0 0 {p2} {p3} 0" size="{p8}" type="capsule"/>
        <body name="aux_1" pos="{p2} {p3} 0">
          <joint name="hip_1" type="hinge" range="-30 30" .../>
          <geom fromto="0 0 0 {p4} {p5} 0" size="{p9}" type="capsule"/>
          <body pos="{p4} {p5} 0">
            <joint name="ankle_1" type="hinge" range="30 70" .../>
            <geom fromto="0 0 0 {p6} {p7} 0" size="{p10}" type="capsule"/>
            <geom name="left_foot_geom" pos="{p6} {p7} 0" size="{p10}" type="sphere"/>
          </body>
        </body>
      </body>
      <!-- front_right_leg, back_leg, right_back_leg: same structure with sign flips -->
      ...
    </body>
  </worldbody>
  <actuator>
    <motor joint="hip_1" .../> <motor joint="ankle_1" .../>
    ... <!-- 8 motors total: hip + ankle for each of 4 legs -->
  </actuator>
</mujoco>
