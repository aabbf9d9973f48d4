// Subscriber for softtwin/<robot>/armature (QoS 0): parses the DTStacks-style JSON with JsonUtility,
// checks it, and hands it to the processor. A bad payload is counted and skipped, never applied half.
using UnityEngine;

namespace Softtwin.Headset
{
    public class SofttwinArmatureSubscriber : SofttwinMqttSubscriber
    {
        public SofttwinArmatureProcessor processor;

        public long LastSeq { get; private set; }

        protected override string Leaf { get { return "armature"; } }

        protected override string Consume(string json)
        {
            ArmatureMsg msg = JsonUtility.FromJson<ArmatureMsg>(json);
            string problem = PoseMath.Problem(msg);
            if (problem != null) return problem;
            LastSeq = msg.header.seq;
            return processor != null ? processor.Process(msg) : "no processor assigned";
        }
    }
}
