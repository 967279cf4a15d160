<?xml version='1.0' encoding='UTF-8'?>
<!-- The performance diagram (Fig. 3) of a synchro run, for PlotJuggler 3 (File > Load layout, or
     plotjuggler -l synchro_plotjuggler.xml). Joint states are plotted on their header stamps
     (simulation time: use_header_stamp); PlotJuggler names a JointState's elements
     <topic>/<joint name>/<field>. /synchro/phase and /synchro/shift_force carry no header and
     use the receive time. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="performance diagram" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.25;0.25;0.25;0.25" count="4">
     <DockArea name="axial position / m">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="-0.001000" top="0.010000"/>
       <limitY/>
       <curve name="/synchro/joint_states/sleeve_axial/position" color="#1f77b4"/>
       <curve name="/synchro/joint_states/ring_axial/position" color="#ff7f0e"/>
      </plot>
     </DockArea>
     <DockArea name="shift force / N (applied; command)">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="600.000000"/>
       <limitY/>
       <curve name="/synchro/joint_states/sleeve_axial/effort" color="#d62728"/>
       <curve name="/synchro/shift_force/data" color="#7f7f7f"/>
      </plot>
     </DockArea>
     <DockArea name="speed / rad/s">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0.000000" right="1.000000" bottom="70.000000" top="110.000000"/>
       <limitY/>
       <curve name="/synchro/joint_states/sleeve_rotation/velocity" color="#1f77b4"/>
       <curve name="/synchro/joint_states/ring_rotation/velocity" color="#ff7f0e"/>
       <curve name="/synchro/joint_states/gear_rotation/velocity" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="sub-phase">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Steps">
       <range left="0.000000" right="1.000000" bottom="0.000000" top="1.000000"/>
       <limitY/>
       <curve name="/synchro/phase/data" color="#9467bd"/>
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
   <selected_topics value="/synchro/joint_states;/synchro/phase;/synchro/shift_force"/>
  </plugin>
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="true"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <boolean_strings_to_number value="true"/>
   <remove_suffix_from_strings value="true"/>
   <selected_topics value="/synchro/joint_states;/synchro/phase;/synchro/shift_force"/>
  </plugin>
 </Plugins>
 <previouslyLoaded_Datafiles/>
 <customMathEquations/>
 <snippets/>
</root>
