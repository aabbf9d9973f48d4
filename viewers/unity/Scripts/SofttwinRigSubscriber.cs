// Subscriber for the retained softtwin/<robot>/rig (QoS 1): a headset that connects late learns the
// bone names, parents and rest pose, checks them against the imported rig, and starts at rest.
using UnityEngine;

namespace Softtwin.Headset
{
    public class SofttwinRigSubscriber : SofttwinMqttSubscriber
    {
        public SofttwinArmatureProcessor processor;

        public RigMsg Rig { get; private set; }

        protected override string Leaf { get { return "rig"; } }
        protected override byte Qos { get { return uPLibrary.Networking.M2Mqtt.Messages.MqttMsgBase.QOS_LEVEL_AT_LEAST_ONCE; } }

        protected override string Consume(string json)
        {
            RigMsg rig = JsonUtility.FromJson<RigMsg>(json);
            string problem = PoseMath.Problem(rig);
            if (problem != null) return problem;
            if (rig.units != "m" || rig.coordinates != "unity-left-handed-y-up")
                return "rig in " + rig.units + " / " + rig.coordinates + ", expected m / unity-left-handed-y-up";
            Rig = rig;
            if (processor == null) return "no processor assigned";
            Debug.Log("softtwin: rig of " + rig.robot + " (" + rig.profile + ", " + rig.name.Length + " bones, mesh "
                      + rig.mesh.path + " sha256 " + rig.mesh.sha256 + ")");
            return processor.SetRig(rig);
        }
    }
}
