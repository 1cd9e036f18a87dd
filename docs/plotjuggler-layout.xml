<?xml version='1.0' encoding='UTF-8'?>
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="Tandem" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.5;0.5">
     <DockArea name="height">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range bottom="0" top="1" left="0" right="1"/>
       <limitY/>
       <curve name="/tandem/state/z_m" color="#1f77b4"/>
       <curve name="/tandem/state/ref_z_m" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="thrust">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range bottom="0" top="1" left="0" right="1"/>
       <limitY/>
       <curve name="/tandem/command/thrust_n" color="#1ac938"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <previouslyLoaded_Datafiles>
  <fileInfo filename="flight.mcap" prefix="">
   <plugin ID="DataLoad MCAP">
    <parameters use_timestamp="0" use_mcap_log_time="0" clamp_large_arrays="0" max_array_size="500" selected_topics="/tandem/state;/tandem/command;/tandem/pose;/tf"/>
   </plugin>
  </fileInfo>
 </previouslyLoaded_Datafiles>
</root>
