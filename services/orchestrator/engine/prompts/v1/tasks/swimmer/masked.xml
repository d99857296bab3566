<mujoco model="swimmer">
  <compiler .../> <option density="4000" viscosity="0.1" integrator="RK4" timestep="0.01" .../> <default .../> <asset .../>
  <worldbody>
    <body name="torso" pos="0 0 {height}">
      <geom type="capsule" fromto="{p1 + p2 / 2} 0 0 {p2 / 2} 0 0" size="{p4}"/>
      <joint name="slider1" type="slide" axis="1 0 0"/> <joint name="slider2" type="slide" axis="0 1 0"/> <joint name="rot" type="hinge" axis="0 0 1"/>
      <body name="mid" pos="{p2 / 2} 0 0">
        <geom type="capsule" fromto="0 0 0 {-p2} 0 0" size="{p5}"/>
        <joint name="rot2" type="hinge" axis="0 0 1" range="-100 100"/>
        <body name="back" pos="{-p2} 0 0">
          <geom type="capsule" fromto="0 0 0 {-p3} 0 0" size="{p6}"/>
          <joint name="rot3" type="hinge" axis="0 0 1" range="-100 100"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator> <motor joint="rot2" gear="150"/> <motor joint="rot3" gear="150"/> </actuator>
</mujoco>
