<?xml version="1.0" encoding="UTF-8"?>
<!--
  SROS2 access policy of the microrobot_control graph: which node may publish and subscribe
  what, and which services it offers. Generate the keystore and permissions with it on a ROS 2
  installation whose DDS has the security plugins (docs/network.md, Security):

    ros2 security create_keystore keystore
    ros2 security create_permission keystore /microrobot_control/<node> config/sros2_policy.xml

  and run each node with ROS_SECURITY_ENABLE=true, ROS_SECURITY_STRATEGY=Enforce,
  ROS_SECURITY_KEYSTORE=keystore and its enclave /microrobot_control/<node> (the ros-args
  option "enclave"). Topic names are relative to the node's namespace, as in the code; the
  node interfaces every rclpy node has (parameter services, rosout, parameter_events) are listed
  per node. test/test_security.py checks that it lets each node publish exactly what its code publishes.
-->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/microrobot_control/plant_simulator">
      <profiles>
        <profile ns="/" node="plant_simulator">
          <topics publish="ALLOW">
            <topic>measured_position</topic>
            <topic>ground_truth</topic>
            <topic>clock</topic>
            <topic>vessel/markers</topic>
            <topic>diagnostics</topic>
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>applied_gradient</topic>
            <topic>parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/microrobot_control/observer">
      <profiles>
        <profile ns="/" node="observer">
          <topics publish="ALLOW">
            <topic>state_estimate</topic>
            <topic>diagnostics</topic>
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>measured_position</topic>
            <topic>applied_gradient</topic>
            <topic>clock</topic>
            <topic>parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/microrobot_control/controller">
      <profiles>
        <profile ns="/" node="controller">
          <topics publish="ALLOW">
            <topic>gradient_command</topic>
            <topic>diagnostics</topic>
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>state_estimate</topic>
            <topic>measured_position</topic>
            <topic>reference</topic>
            <topic>applied_gradient</topic>
            <topic>clock</topic>
            <topic>parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/reset</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/microrobot_control/coil_driver">
      <profiles>
        <profile ns="/" node="coil_driver">
          <topics publish="ALLOW">
            <topic>applied_gradient</topic>
            <topic>coil_currents</topic>
            <topic>diagnostics</topic>
            <topic>~/transition_event</topic>
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>gradient_command</topic>
            <topic>measured_position</topic>
            <topic>clock</topic>
            <topic>parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/reset</service>
            <service>~/change_state</service>
            <service>~/get_state</service>
            <service>~/get_available_states</service>
            <service>~/get_available_transitions</service>
            <service>~/get_transition_graph</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/microrobot_control/falcon_joystick">
      <profiles>
        <profile ns="/" node="falcon_joystick">
          <topics publish="ALLOW">
            <topic>reference</topic>
            <topic>falcon/pose</topic>
            <topic>falcon/buttons</topic>
            <topic>falcon/state</topic>
            <topic>diagnostics</topic>
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>falcon/force_command</topic>
            <topic>state_estimate</topic>
            <topic>measured_position</topic>
            <topic>parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/microrobot_control/bag_player">
      <profiles>
        <profile ns="/" node="bag_player">
          <topics publish="ALLOW">
            <topic>reference</topic>
            <topic>falcon/pose</topic>
            <topic>falcon/buttons</topic>
            <topic>diagnostics</topic>
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>clock</topic>
            <topic>measured_position</topic>
            <topic>parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/microrobot_control/bag_recorder">
      <profiles>
        <!-- records, never publishes a topic of the graph -->
        <profile ns="/" node="bag_recorder">
          <topics publish="ALLOW">
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>reference</topic>
            <topic>falcon/pose</topic>
            <topic>falcon/buttons</topic>
            <topic>falcon/force_command</topic>
            <topic>falcon/state</topic>
            <topic>measured_position</topic>
            <topic>ground_truth</topic>
            <topic>state_estimate</topic>
            <topic>gradient_command</topic>
            <topic>applied_gradient</topic>
            <topic>coil_currents</topic>
            <topic>clock</topic>
            <topic>diagnostics</topic>
            <topic>parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/microrobot_control/arming">
      <profiles>
        <!-- the operator's commands: arm, disarm, reset; nothing else -->
        <profile ns="/" node="arming">
          <topics publish="ALLOW">
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <services request="ALLOW">
            <service>coil_driver/change_state</service>
            <service>coil_driver/get_state</service>
            <service>coil_driver/reset</service>
            <service>controller/reset</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
