<?xml version='1.0' encoding='UTF-8'?>
<!-- A synchro run for PlotJuggler 3 (File > Load layout, or plotjuggler -l synchro_plotjuggler.xml).
     Every series is plotted on its header stamp, the simulation time (use_header_stamp).
     PlotJuggler names a JointState's elements <topic>/<name>/<field>: joint_states by joint,
     internal_named by internal quantity (its values are in position). Tab 1: the performance
     diagram (Fig. 3) and the sub-phase code; tab 2: every internal quantity. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="performance diagram" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.250000;0.250000;0.250000;0.250000" count="4">
     <DockArea name="sub-phase code (1=1a, 2=1b, 3=1c, 4=1d, 5=1e, 6=1f, 7=2, 8=3a, 9=3b, 10=3c, 11=4, 20=engaged, 21=clash)">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Steps">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/internal_named/phase_code/position" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="axial position / m">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/joint_states/sleeve_axial/position" color="#1f77b4"/>
       <curve name="/synchro/joint_states/ring_axial/position" color="#ff7f0e"/>
      </plot>
     </DockArea>
     <DockArea name="shift force / N (applied; command as received; sleeve effort)">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/internal_named/shift_force_applied/position" color="#1f77b4"/>
       <curve name="/synchro/internal_named/shift_force_command/position" color="#ff7f0e"/>
       <curve name="/synchro/joint_states/sleeve_axial/effort" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="speed / rad/s">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/joint_states/sleeve_rotation/velocity" color="#1f77b4"/>
       <curve name="/synchro/joint_states/ring_rotation/velocity" color="#ff7f0e"/>
       <curve name="/synchro/joint_states/gear_rotation/velocity" color="#2ca02c"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="internal quantities" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.125000;0.125000;0.125000;0.125000;0.125000;0.125000;0.125000;0.125000" count="8">
     <DockArea name="sub-phase code">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Steps">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/internal_named/phase_code/position" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="torques / N m">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/internal_named/cone_torque/position" color="#1f77b4"/>
       <curve name="/synchro/internal_named/spline_torque/position" color="#ff7f0e"/>
       <curve name="/synchro/internal_named/drive_torque/position" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="contact forces / N">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/internal_named/cone_normal_force/position" color="#1f77b4"/>
       <curve name="/synchro/internal_named/chamfer_force/position" color="#ff7f0e"/>
      </plot>
     </DockArea>
     <DockArea name="slip / rad/s">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/internal_named/slip/position" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="friction power / W">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/internal_named/friction_power/position" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="flags / 0/1">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Steps">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/internal_named/synchronized/position" color="#1f77b4"/>
       <curve name="/synchro/internal_named/engaged/position" color="#ff7f0e"/>
      </plot>
     </DockArea>
     <DockArea name="start of the current phase / s">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/internal_named/phase_start/position" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="Lagrange multipliers / N or N m">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/internal_named/lambda_drive/position" color="#1f77b4"/>
       <curve name="/synchro/internal_named/lambda_ring_rest/position" color="#ff7f0e"/>
       <curve name="/synchro/internal_named/lambda_index/position" color="#2ca02c"/>
       <curve name="/synchro/internal_named/lambda_film_gap/position" color="#d62728"/>
       <curve name="/synchro/internal_named/lambda_ring_block/position" color="#9467bd"/>
       <curve name="/synchro/internal_named/lambda_cone_contact/position" color="#8c564b"/>
       <curve name="/synchro/internal_named/lambda_chamfer/position" color="#e377c2"/>
       <curve name="/synchro/internal_named/lambda_cone_stick/position" color="#7f7f7f"/>
       <curve name="/synchro/internal_named/lambda_engaging_chamfer/position" color="#bcbd22"/>
       <curve name="/synchro/internal_named/lambda_gear_lock/position" color="#17becf"/>
       <curve name="/synchro/internal_named/cone_friction_work/position" color="#1f77b4"/>
       <curve name="/synchro/internal_named/cone_temperature/position" color="#ff7f0e"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="DataLoad ROS2 bags">
   <use_header_stamp value="true"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <boolean_strings_to_number value="true"/>
   <remove_suffix_from_strings value="true"/>
   <selected_topics value="/synchro/joint_states;/synchro/internal_named"/>
  </plugin>
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="true"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <boolean_strings_to_number value="true"/>
   <remove_suffix_from_strings value="true"/>
   <selected_topics value="/synchro/joint_states;/synchro/internal_named"/>
  </plugin>
 </Plugins>
 <previouslyLoaded_Datafiles/>
 <customMathEquations/>
 <snippets/>
</root>
